//! Byte-level text handling shared by the format readers: encoding and line-ending detection,
//! a line cursor with 1-based line numbers, field splitting, and fast `.`/`,` number parsing.
//!
//! The data rows are parsed straight from the file's bytes (no per-line `String`, no regex):
//! [`read_rows`] walks a buffer field by field and pushes into preallocated `Vec<f64>` columns.
//! Header strings (names, units) are decoded from cp1252 only when the file is not UTF-8.

use std::borrow::Cow;

use serde::Serialize;

use super::Encoding;

/// How the lines of a file end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LineEnding {
    Lf,
    Crlf,
    /// Old Mac style, lone `\r` (normalised to `\n` before parsing).
    Cr,
    /// Both `\r\n` and lone `\n`.
    Mixed,
    /// A single line without any line end.
    None,
}

/// A file's bytes after BOM removal, with what was learnt about its encoding.
pub(crate) struct Text<'a> {
    pub body: Cow<'a, [u8]>,
    pub encoding: Encoding,
    pub line_ending: LineEnding,
    /// The file started with a UTF-8 byte-order mark.
    pub had_bom: bool,
    /// Every field was in double quotes (a TestSuite CSV export), removed (see [`unquote`]).
    pub unquoted: bool,
}

const UTF8_BOM: &[u8] = &[0xEF, 0xBB, 0xBF];

/// Decide encoding (valid UTF-8 => UTF-8, else cp1252) and line ending.
pub(crate) fn decode(bytes: &[u8]) -> Text<'_> {
    let (had_bom, rest) = match bytes.strip_prefix(UTF8_BOM) {
        Some(r) => (true, r),
        None => (false, bytes),
    };
    let valid_utf8 = encoding_rs::Encoding::utf8_valid_up_to(rest) == rest.len();
    let encoding = match (had_bom, valid_utf8) {
        (true, _) => Encoding::Utf8Bom,
        (false, true) => Encoding::Utf8,
        (false, false) => Encoding::Latin1,
    };
    let line_ending = detect_line_ending(rest);
    let body = if line_ending == LineEnding::Cr {
        Cow::Owned(rest.iter().map(|&b| if b == b'\r' { b'\n' } else { b }).collect())
    } else {
        Cow::Borrowed(rest)
    };
    let unquoted = is_quoted(&body);
    let body = if unquoted { Cow::Owned(unquote(&body)) } else { body };
    Text { body, encoding, line_ending, had_bom, unquoted }
}

/// Are the fields quoted? Either every field, as TestSuite writes its CSV exports (`"Zeit ";"Laufzeit "`,
/// `"296,95";"276,71"`): the first non-blank line is one quoted field or more, and so is the first
/// line that holds a digit after it. Or the data rows, under a preamble and header that are
/// not (Instron Bluehill's raw data CSV: `Geometry;0`, `Time;Extension;Load`, `(s);(mm);(N)`, then
/// `"0,10000";"0,00578";"0,30490"`): the last two non-blank lines are quoted and hold digits.
fn is_quoted(body: &[u8]) -> bool {
    let quoted_line = |l: &[u8]| {
        let t = trim(l);
        t.len() >= 2 && t[0] == b'"' && t[t.len() - 1] == b'"'
    };
    let has_digit = |l: &[u8]| l.iter().any(u8::is_ascii_digit);
    let mut lines = body.split(|&b| b == b'\n').filter(|l| !is_blank(l));
    let all_fields = match lines.next() {
        Some(first) if quoted_line(first) => lines.find(|l| has_digit(l)).is_some_and(quoted_line),
        _ => false,
    };
    let mut last = body.rsplit(|&b| b == b'\n').filter(|l| !is_blank(l)).take(2);
    let data_rows = last.by_ref().filter(|l| quoted_line(l) && has_digit(l)).count() == 2;
    all_fields || data_rows
}

/// The text with its CSV quoting removed: the quotes around fields dropped and a doubled quote
/// inside one kept as one; separators inside quotes stay as they are (only preamble lines hold
/// them), and so do the lines, so line numbers are those of the file. Where commas separate the
/// fields and quoted numbers have decimal commas (`"0,5","1,25"`), the separating commas become
/// semicolons, so that neither is taken for the other.
pub(crate) fn unquote(body: &[u8]) -> Vec<u8> {
    let comma_separated = body.windows(3).any(|w| w == b"\",\"");
    let outside_comma = if comma_separated && has_quoted_decimal_comma(body) { b';' } else { b',' };
    let mut out = Vec::with_capacity(body.len());
    let mut in_quotes = false;
    let mut i = 0;
    while i < body.len() {
        match body[i] {
            b'"' if in_quotes && body.get(i + 1) == Some(&b'"') => {
                out.push(b'"');
                i += 1;
            }
            b'"' => in_quotes = !in_quotes,
            b'\n' => {
                // a quote left open ends with its line
                in_quotes = false;
                out.push(b'\n');
            }
            b',' if !in_quotes => out.push(outside_comma),
            b => out.push(b),
        }
        i += 1;
    }
    out
}

/// Does a quoted field hold a number with a decimal comma (`"-40,25"`, `"2,1E-05"`)?
fn has_quoted_decimal_comma(body: &[u8]) -> bool {
    let mut rest = body;
    while let Some(open) = rest.iter().position(|&b| b == b'"') {
        let after = &rest[open + 1..];
        let Some(close) = after.iter().position(|&b| b == b'"' || b == b'\n') else { return false };
        let field = trim(&after[..close]);
        if field.contains(&b',') && parse_field(field, b',').is_some() {
            return true;
        }
        rest = &after[(close + 1).min(after.len())..];
    }
    false
}

/// Line ending from the first 64 KiB (enough lines for any export; the whole file would cost as
/// much as parsing it).
fn detect_line_ending(b: &[u8]) -> LineEnding {
    let head = &b[..b.len().min(64 * 1024)];
    let (mut lf, mut crlf, mut cr) = (0usize, 0usize, false);
    let mut prev = 0u8;
    for &c in head {
        if c == b'\n' {
            lf += 1;
            crlf += (prev == b'\r') as usize;
        }
        cr |= c == b'\r';
        prev = c;
    }
    if lf == 0 {
        return if cr { LineEnding::Cr } else { LineEnding::None };
    }
    if crlf == 0 {
        LineEnding::Lf
    } else if crlf == lf {
        LineEnding::Crlf
    } else {
        LineEnding::Mixed
    }
}

/// Decode a header fragment (name, unit, key) to a `String` in the file's encoding.
pub(crate) fn to_string(bytes: &[u8], encoding: Encoding) -> String {
    match encoding {
        Encoding::Utf8 | Encoding::Utf8Bom => String::from_utf8_lossy(bytes).into_owned(),
        Encoding::Latin1 => encoding_rs::WINDOWS_1252.decode_without_bom_handling(bytes).0.into_owned(),
    }
}

/// First offending byte if the start of the file looks binary (NUL or other control bytes).
pub(crate) fn binary_byte(body: &[u8]) -> Option<(usize, u8)> {
    body.iter()
        .take(64 * 1024)
        .position(|&b| b == 0 || (b < 0x20 && !matches!(b, b'\t' | b'\n' | b'\r' | 0x0C)))
        .map(|i| (i, body[i]))
}

/// Show a byte string in an error message: decoded lossily, tabs visible, shortened.
pub(crate) fn show(bytes: &[u8]) -> String {
    let s = encoding_rs::WINDOWS_1252.decode_without_bom_handling(bytes).0;
    let s: String =
        if std::str::from_utf8(bytes).is_ok() { String::from_utf8_lossy(bytes).into_owned() } else { s.into_owned() };
    let mut out = String::new();
    for (i, ch) in s.chars().enumerate() {
        if i >= 80 {
            out.push('…');
            break;
        }
        match ch {
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => out.push('?'),
            c => out.push(c),
        }
    }
    out
}

/// Trim ASCII white space (space, tab, CR, LF) from both ends.
pub(crate) fn trim(b: &[u8]) -> &[u8] {
    let start = b.iter().position(|c| !c.is_ascii_whitespace()).unwrap_or(b.len());
    let end = b.iter().rposition(|c| !c.is_ascii_whitespace()).map_or(start, |e| e + 1);
    &b[start..end.max(start)]
}

pub(crate) fn is_blank(b: &[u8]) -> bool {
    b.iter().all(|c| c.is_ascii_whitespace())
}

/// Field separator of data and header rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Sep {
    Tab,
    Comma,
    Semicolon,
    /// One or more spaces or tabs.
    Whitespace,
}

impl Sep {
    pub fn describe(self) -> &'static str {
        match self {
            Sep::Tab => "tabs",
            Sep::Comma => "commas",
            Sep::Semicolon => "semicolons",
            Sep::Whitespace => "white space",
        }
    }
    #[inline]
    pub(crate) fn is_sep(self, b: u8) -> bool {
        match self {
            Sep::Tab => b == b'\t',
            Sep::Comma => b == b',',
            Sep::Semicolon => b == b';',
            Sep::Whitespace => b == b' ' || b == b'\t',
        }
    }
}

/// Split a line into fields, each trimmed of white space; trailing empty fields (tab padding) dropped.
pub(crate) fn split_fields(line: &[u8], sep: Sep) -> Vec<&[u8]> {
    let mut out: Vec<&[u8]> = match sep {
        Sep::Whitespace => line.split(|&b| b == b' ' || b == b'\t').filter(|f| !f.is_empty()).collect(),
        _ => line.split(|&b| sep.is_sep(b)).map(trim).collect(),
    };
    while out.last().is_some_and(|f| f.is_empty()) {
        out.pop();
    }
    out
}

/// A cursor over the lines of a buffer. `line` is the 1-based number of the line at `pos`.
pub(crate) struct Cursor<'a> {
    pub buf: &'a [u8],
    pub pos: usize,
    pub line: usize,
}

impl<'a> Cursor<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Cursor { buf, pos: 0, line: 1 }
    }

    pub fn at_end(&self) -> bool {
        self.pos >= self.buf.len()
    }

    /// The line at the cursor without its line end, and the position just after it.
    pub fn peek(&self) -> Option<(&'a [u8], usize)> {
        if self.at_end() {
            return None;
        }
        Some(line_at(self.buf, self.pos))
    }

    /// Take the line at the cursor: (line number, content without line end).
    pub fn next_line(&mut self) -> Option<(usize, &'a [u8])> {
        let (content, next) = self.peek()?;
        let n = self.line;
        self.pos = next;
        self.line += 1;
        Some((n, content))
    }

    /// Skip blank lines.
    pub fn skip_blank(&mut self) {
        while let Some((l, _)) = self.peek() {
            if !is_blank(l) {
                break;
            }
            self.next_line();
        }
    }

    /// True if only white space remains from `pos` on.
    pub fn rest_is_blank_from(&self, pos: usize) -> bool {
        is_blank(&self.buf[pos.min(self.buf.len())..])
    }
}

/// The line starting at `pos` (without `\r\n`/`\n`) and the start of the next line.
#[inline]
pub(crate) fn line_at(buf: &[u8], pos: usize) -> (&[u8], usize) {
    let rest = &buf[pos..];
    match rest.iter().position(|&b| b == b'\n') {
        Some(i) => {
            let mut content = &rest[..i];
            if let Some(c) = content.strip_suffix(b"\r") {
                content = c;
            }
            (content, pos + i + 1)
        }
        None => {
            let content = rest.strip_suffix(b"\r").unwrap_or(rest);
            (content, buf.len())
        }
    }
}

/// Lines of the body: content without its line end, and the line end as written.
pub(crate) fn lines_with_ends(body: &[u8]) -> impl Iterator<Item = (&[u8], &[u8])> {
    let mut pos = 0;
    std::iter::from_fn(move || {
        if pos >= body.len() {
            return None;
        }
        let (content, next) = line_at(body, pos);
        let end = &body[pos + content.len()..next];
        pos = next;
        Some((content, end))
    })
}

/// The field separator of a table's row: tab if it has one, else semicolon, else comma; `None`
/// without any of them.
pub(crate) fn row_separator(line: &[u8]) -> Option<u8> {
    [b'\t', b';', b','].into_iter().find(|s| line.contains(s))
}

// ---------------------------------------------------------------------------------------------
// Numbers
// ---------------------------------------------------------------------------------------------

const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20,
    1e21, 1e22,
];

/// Parse a number at `b[i..]` with decimal separator `dec` (`.` or `,`): optional sign, digits,
/// optional fraction, optional exponent (`e`/`E`), or `NaN`/`Inf`/`Infinity`.
/// Returns the value and the index just after the number. Exactly rounded: the Clinger fast
/// path when at most 19 digits are written (the mantissa is then exact in a `u64`), it is at most
/// 2^53 and the power of ten at most 22, else `fast_float2` on the token. Fraction digits are
/// taken eight at a time (SWAR) when eight follow.
#[inline]
pub(crate) fn scan_number(b: &[u8], mut i: usize, dec: u8) -> Option<(f64, usize)> {
    let start = i;
    let mut neg = false;
    match b.get(i) {
        Some(b'-') => {
            neg = true;
            i += 1;
        }
        Some(b'+') => i += 1,
        Some(c) if !c.is_ascii_digit() && *c != dec => return scan_special(b, i, false),
        _ => {}
    }
    if b.get(i).is_some_and(u8::is_ascii_alphabetic) {
        return scan_special(b, i, neg);
    }
    // digits are accumulated with wrapping arithmetic: exact whenever there are at most 19
    let int_start = i;
    let (mut mant, after_int) = byte_digits(b, i, 0);
    i = after_int;
    let mut ndigits = i - int_start;
    let mut frac_digits = 0usize;
    if b.get(i) == Some(&dec) {
        i += 1;
        let frac_start = i;
        while let Some(chunk) = b.get(i..i + 8) {
            let v = u64::from_le_bytes(chunk.try_into().expect("8 bytes"));
            if !is_eight_digits(v) {
                break;
            }
            mant = mant.wrapping_mul(100_000_000).wrapping_add(eight_digits(v));
            i += 8;
        }
        // the last (fewer than eight) fraction digits at once where eight bytes follow
        if let Some(chunk) = b.get(i..i + 8) {
            let v = u64::from_le_bytes(chunk.try_into().expect("8 bytes"));
            let n = digit_run(v);
            mant = mant.wrapping_mul(POW10_U64[n]).wrapping_add(leading_digits(v, n));
            i += n;
        } else {
            (mant, i) = byte_digits(b, i, mant);
        }
        frac_digits = i - frac_start;
        ndigits += frac_digits;
    }
    if ndigits == 0 {
        return None;
    }
    let mut exp10 = -(frac_digits as i64);
    if let Some(b'e' | b'E') = b.get(i) {
        let mut j = i + 1;
        let mut eneg = false;
        if let Some(&s @ (b'-' | b'+')) = b.get(j) {
            eneg = s == b'-';
            j += 1;
        }
        if b.get(j).is_some_and(u8::is_ascii_digit) {
            let mut e: i64 = 0;
            while let Some(&c) = b.get(j) {
                if !c.is_ascii_digit() {
                    break;
                }
                if e < 100_000 {
                    e = e * 10 + (c - b'0') as i64;
                }
                j += 1;
            }
            exp10 += if eneg { -e } else { e };
            i = j;
        }
    }
    if ndigits <= 19 {
        if mant == 0 {
            return Some((if neg { -0.0 } else { 0.0 }, i));
        }
        if mant <= (1u64 << 53) && (-22..=22).contains(&exp10) {
            let m = mant as f64;
            let v = if exp10 >= 0 { m * POW10[exp10 as usize] } else { m / POW10[(-exp10) as usize] };
            return Some((if neg { -v } else { v }, i));
        }
    }
    slow_parse(&b[start..i], dec).map(|v| (v, i))
}

/// The ASCII digits from `b[i..]` appended one byte at a time to `mant` (wrapping): the new
/// mantissa and the index after the digits.
#[inline(always)]
fn byte_digits(b: &[u8], mut i: usize, mut mant: u64) -> (u64, usize) {
    while let Some(&c) = b.get(i) {
        let d = c.wrapping_sub(b'0');
        if d > 9 {
            break;
        }
        mant = mant.wrapping_mul(10).wrapping_add(d as u64);
        i += 1;
    }
    (mant, i)
}

/// `'0'` in every byte.
const ZEROS: u64 = 0x3030_3030_3030_3030;

/// Powers of ten exact in a `u64`, to 10^8.
const POW10_U64: [u64; 9] = [1, 10, 100, 1_000, 10_000, 100_000, 1_000_000, 10_000_000, 100_000_000];

/// The high bit of each byte of `v` that is not an ASCII digit, up to the first such byte: carries
/// and borrows run only towards later bytes, so the first non-digit's flag is exact (the later
/// flags may not be).
#[inline(always)]
fn non_digit_flags(v: u64) -> u64 {
    let above = v.wrapping_add(0x4646_4646_4646_4646);
    let below = v.wrapping_sub(ZEROS);
    (above | below) & 0x8080_8080_8080_8080
}

/// The number of ASCII digits that begin the eight bytes of `v` (little endian), 0-8.
#[inline(always)]
fn digit_run(v: u64) -> usize {
    non_digit_flags(v).trailing_zeros() as usize / 8
}

/// The value of the first `n` (0-7) ASCII digits of `v`: the digits are moved to the top bytes
/// and `'0'`s written ahead of them.
#[inline(always)]
fn leading_digits(v: u64, n: usize) -> u64 {
    let n = n as u32;
    eight_digits(v.checked_shl(8 * (8 - n)).unwrap_or(0) | (ZEROS >> (8 * n)))
}

/// Are the eight bytes of `v` (little endian) all ASCII digits?
#[inline(always)]
fn is_eight_digits(v: u64) -> bool {
    non_digit_flags(v) == 0
}

/// The value of eight ASCII digits packed little endian in `v` (first digit in the low byte).
#[inline(always)]
fn eight_digits(v: u64) -> u64 {
    const MASK: u64 = 0x0000_00FF_0000_00FF;
    const MUL1: u64 = 0x000F_4240_0000_0064; // 100 + (1000000 << 32)
    const MUL2: u64 = 0x0000_2710_0000_0001; // 1 + (10000 << 32)
    let v = v.wrapping_sub(0x3030_3030_3030_3030);
    let v = v.wrapping_mul(10).wrapping_add(v >> 8);
    let v1 = (v & MASK).wrapping_mul(MUL1);
    let v2 = ((v >> 16) & MASK).wrapping_mul(MUL2);
    (v1.wrapping_add(v2) >> 32) as u32 as u64
}

#[cold]
fn slow_parse(token: &[u8], dec: u8) -> Option<f64> {
    if dec == b'.' {
        return fast_float2::parse::<f64, _>(token).ok();
    }
    let swap = |c: &u8| if *c == dec { b'.' } else { *c };
    let mut buf = [0u8; 128];
    if token.len() <= buf.len() {
        for (d, c) in buf.iter_mut().zip(token) {
            *d = swap(c);
        }
        fast_float2::parse::<f64, _>(&buf[..token.len()]).ok()
    } else {
        fast_float2::parse::<f64, _>(token.iter().map(swap).collect::<Vec<u8>>()).ok()
    }
}

#[cold]
fn scan_special(b: &[u8], i: usize, neg: bool) -> Option<(f64, usize)> {
    let rest = &b[i..];
    let starts = |w: &[u8]| rest.len() >= w.len() && rest[..w.len()].eq_ignore_ascii_case(w);
    let (v, len) = if starts(b"infinity") {
        (f64::INFINITY, 8)
    } else if starts(b"inf") {
        (f64::INFINITY, 3)
    } else if starts(b"nan") {
        (f64::NAN, 3)
    } else {
        return None;
    };
    Some((if neg { -v } else { v }, i + len))
}

/// Parse a whole field (already trimmed) as a number.
pub(crate) fn parse_field(field: &[u8], dec: u8) -> Option<f64> {
    match scan_number(field, 0, dec) {
        Some((v, end)) if end == field.len() => Some(v),
        _ => None,
    }
}

/// Is the field a number with either decimal mark (`1.5`, `1,5`)?
pub(crate) fn is_number_any_mark(field: &[u8]) -> bool {
    parse_field(field, b'.').is_some() || parse_field(field, b',').is_some()
}

/// True if the token could be the beginning of a number cut short (a truncated last row).
pub(crate) fn is_number_prefix(tok: &[u8], dec: u8) -> bool {
    let mut seen_e = false;
    let mut prev = 0u8;
    for (k, &c) in tok.iter().enumerate() {
        let ok = c.is_ascii_digit()
            || c == dec
            || ((c == b'-' || c == b'+') && (k == 0 || prev == b'e' || prev == b'E'))
            || ((c == b'e' || c == b'E') && !seen_e && k > 0);
        if !ok {
            return false;
        }
        seen_e |= c == b'e' || c == b'E';
        prev = c;
    }
    true
}

/// Decimal separator used by the numeric fields of `lines` (`None` if no field has a fraction).
/// A field counts when it looks like a number (digits, sign, `.`/`,`, exponent only).
pub(crate) fn infer_decimal<'a>(lines: impl Iterator<Item = &'a [u8]>, sep: Sep) -> Option<u8> {
    let (mut commas, mut points) = (0usize, 0usize);
    for line in lines {
        for f in split_fields(line, sep) {
            if f.is_empty() || !f.iter().any(u8::is_ascii_digit) {
                continue;
            }
            if !f.iter().all(|&c| c.is_ascii_digit() || matches!(c, b'-' | b'+' | b'.' | b',' | b'e' | b'E')) {
                continue;
            }
            let c = f.iter().filter(|&&c| c == b',').count();
            let p = f.iter().filter(|&&c| c == b'.').count();
            match (c, p) {
                (1, 0) if sep != Sep::Comma => commas += 1,
                (0, 1) => points += 1,
                _ => {}
            }
        }
    }
    match (commas, points) {
        (0, 0) => None,
        (c, p) if c > p => Some(b','),
        _ => Some(b'.'),
    }
}

/// If the line holds nothing but numbers: its separator, decimal separator and field count.
/// Tab or semicolon when present; with commas, white space + decimal comma or comma-separated.
pub(crate) fn numeric_line(line: &[u8]) -> Option<(Sep, u8, usize)> {
    let t = trim(line);
    if t.is_empty() {
        return None;
    }
    let candidates: &[(Sep, &[u8])] = if t.contains(&b'\t') {
        &[(Sep::Tab, b".,")]
    } else if t.contains(&b';') {
        &[(Sep::Semicolon, b".,")]
    } else if t.contains(&b',') {
        &[(Sep::Whitespace, b","), (Sep::Comma, b".")]
    } else {
        &[(Sep::Whitespace, b".")]
    };
    for &(sep, decs) in candidates {
        let fields = split_fields(t, sep);
        if fields.is_empty() {
            continue;
        }
        for &dec in decs {
            if fields.iter().all(|f| parse_field(f, dec).is_some()) {
                return Some((sep, dec, fields.len()));
            }
        }
    }
    None
}

// ---------------------------------------------------------------------------------------------
// Data rows (the hot loop)
// ---------------------------------------------------------------------------------------------

/// Number format of a table: field separator and decimal separator.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NumFmt {
    pub sep: Sep,
    pub dec: u8,
}

impl NumFmt {
    pub fn describe(&self) -> String {
        let d = if self.dec == b',' { "decimal comma" } else { "decimal point" };
        format!("separated by {}, {d}", self.sep.describe())
    }
}

/// For a line that starts like a number but is not one (`10,0x2\t...`), the message a bad row
/// gets: which field was expected to be a number and what was found instead.
pub(crate) fn bad_first_field(line: &[u8], fmt: NumFmt, ncols: usize) -> Option<String> {
    let t = line.iter().position(|b| !(*b == b' ' || *b == b'\t')).map_or(&line[..0], |i| &line[i..]);
    let c = *t.first()?;
    if !(c.is_ascii_digit() || c == b'-' || c == b'+' || c == fmt.dec) {
        return None;
    }
    let end = t.iter().position(|&b| fmt.sep.is_sep(b)).unwrap_or(t.len());
    let tok = trim(&t[..end]);
    Some(format!(
        "expected {ncols} numeric field{} {}, found `{}` in field 1",
        if ncols == 1 { "" } else { "s" },
        fmt.describe(),
        show(tok)
    ))
}

/// What went wrong in a data row.
#[derive(Debug, Clone)]
pub(crate) enum RowFaultKind {
    /// Field `index` (0-based) is not a number; byte range of the token in the buffer.
    BadField { index: usize, token: (usize, usize) },
    /// The line ended after `found` fields.
    TooFew { found: usize },
    /// The line holds more than the expected number of fields.
    TooMany,
}

/// A data row that could not be read, located by line number and buffer range.
#[derive(Debug, Clone)]
pub(crate) struct RowFault {
    pub line: usize,
    pub line_start: usize,
    pub line_end: usize,
    /// Start of the next line.
    pub next: usize,
    pub kind: RowFaultKind,
}

impl RowFault {
    /// The message naming what was expected and what was found.
    pub fn message(&self, buf: &[u8], ncols: usize, fmt: NumFmt) -> String {
        let line = &buf[self.line_start..self.line_end];
        let expected =
            format!("expected {ncols} numeric field{} {}", if ncols == 1 { "" } else { "s" }, fmt.describe());
        match &self.kind {
            RowFaultKind::BadField { index, token } => {
                let tok = &buf[token.0..token.1];
                if tok.is_empty() {
                    format!("{expected}, found an empty field {} in `{}`", index + 1, show(line))
                } else {
                    format!("{expected}, found `{}` in field {}", show(tok), index + 1)
                }
            }
            RowFaultKind::TooFew { found } => format!("{expected}, found {found}: `{}`", show(line)),
            RowFaultKind::TooMany => format!("{expected}, found more: `{}`", show(line)),
        }
    }

    /// Could this be a row cut short at the end of the file?
    pub fn looks_truncated(&self, buf: &[u8], fmt: NumFmt) -> bool {
        match &self.kind {
            RowFaultKind::TooFew { found } => *found >= 1,
            RowFaultKind::BadField { token, .. } => {
                let tok = &buf[token.0..token.1];
                // the bad token must be the last thing on the line and look like a cut number
                !tok.is_empty() && is_blank(&buf[token.1..self.line_end]) && is_number_prefix(tok, fmt.dec)
            }
            RowFaultKind::TooMany => false,
        }
    }
}

/// Why [`read_rows`] stopped.
#[derive(Debug)]
pub(crate) enum Stop {
    /// End of the buffer.
    End,
    /// The line at the cursor does not start with a number (header, blank, tag line...).
    NotData,
}

/// Read consecutive data rows of `cols.len()` numeric fields at the cursor, pushing one value per
/// column per row. Stops before the first line whose first field is not a number.
/// On a bad row the columns are left as before that row and the cursor at its start.
pub(crate) fn read_rows(cur: &mut Cursor<'_>, fmt: NumFmt, cols: &mut [Vec<f64>]) -> Result<Stop, RowFault> {
    let buf = cur.buf;
    let n = buf.len();
    let ncols = cols.len();
    let sep = fmt.sep;
    let dec = fmt.dec;
    let mut pos = cur.pos;
    let mut line = cur.line;
    loop {
        if pos >= n {
            cur.pos = pos;
            cur.line = line;
            return Ok(Stop::End);
        }
        let line_start = pos;
        let mut i = pos;
        // leading spaces (and, for whitespace-separated data, tabs)
        while i < n && (buf[i] == b' ' || (sep == Sep::Whitespace && buf[i] == b'\t')) {
            i += 1;
        }
        let mut k = 0;
        let fault = loop {
            // one field: number, optional spaces, then separator or end of line
            let tok_start = i;
            let parsed = scan_number(buf, i, dec);
            let Some((v, mut j)) = parsed else {
                let end = token_end(buf, tok_start, sep);
                if end == tok_start && k > 0 && line_rest_blank(buf, tok_start) {
                    // "1\t2\t\t" with three columns: the line ran out of fields
                    break Some(RowFaultKind::TooFew { found: k });
                }
                break Some(RowFaultKind::BadField { index: k, token: (tok_start, end) });
            };
            let gap_start = j;
            while j < n && (buf[j] == b' ' || (sep == Sep::Whitespace && buf[j] == b'\t')) {
                j += 1;
            }
            let at_eol = j >= n || buf[j] == b'\n' || buf[j] == b'\r';
            let at_sep = !at_eol && (sep.is_sep(buf[j]) || (sep == Sep::Whitespace && j > gap_start));
            if !at_eol && !at_sep {
                break Some(RowFaultKind::BadField { index: k, token: (tok_start, token_end(buf, tok_start, sep)) });
            }
            cols[k].push(v);
            k += 1;
            if k == ncols {
                // trailing padding: separators and spaces up to the end of the line
                while j < n && (sep.is_sep(buf[j]) || buf[j] == b' ') {
                    j += 1;
                }
                if j < n && buf[j] == b'\r' {
                    j += 1;
                }
                if j < n && buf[j] != b'\n' {
                    break Some(RowFaultKind::TooMany);
                }
                i = j;
                break None;
            }
            if at_eol {
                break Some(RowFaultKind::TooFew { found: k });
            }
            // skip the separator (for white space the run is already behind us)
            if sep != Sep::Whitespace {
                j += 1;
                while j < n && buf[j] == b' ' {
                    j += 1;
                }
            }
            i = j;
        };
        match fault {
            None => {
                // i is at '\n' or at the end
                pos = if i < n { i + 1 } else { n };
                line += 1;
            }
            Some(kind) => {
                for c in cols[..k].iter_mut() {
                    c.pop();
                }
                cur.pos = line_start;
                cur.line = line;
                if k == 0 && matches!(kind, RowFaultKind::BadField { .. }) {
                    return Ok(Stop::NotData);
                }
                let (content, next) = line_at(buf, line_start);
                return Err(RowFault { line, line_start, line_end: line_start + content.len(), next, kind });
            }
        }
    }
}

fn line_rest_blank(buf: &[u8], from: usize) -> bool {
    buf[from..].iter().take_while(|&&b| b != b'\n').all(|b| b.is_ascii_whitespace())
}

fn token_end(buf: &[u8], start: usize, sep: Sep) -> usize {
    let mut e = start;
    while e < buf.len() && buf[e] != b'\n' && buf[e] != b'\r' && !sep.is_sep(buf[e]) {
        e += 1;
    }
    // trailing spaces are not part of the token
    while e > start && buf[e - 1] == b' ' {
        e -= 1;
    }
    e
}

/// The sample interval of a time column: the median of the positive differences, refined as the
/// mean of the differences within ±50 % of that median. Gaps between blocks and float32 stalls
/// (zero steps) do not count; the mean removes the bias of float32-quantised steps (a 100 Hz
/// clock printed as float32 near 82 s steps by 0.0100021 or 0.0099945, never by 0.01).
pub(crate) fn sample_interval(t: &[f64]) -> Option<f64> {
    let m = median_positive_interval(t)?;
    let (mut sum, mut n) = (0.0, 0usize);
    for w in t.windows(2) {
        let d = w[1] - w[0];
        if (d - m).abs() <= 0.5 * m {
            sum += d;
            n += 1;
        }
    }
    Some(if n > 0 { sum / n as f64 } else { m })
}

/// Rows to reserve for a table whose first data line has `first_line_len` bytes: generous
/// (lines shorter by a quarter still fit), so the columns are allocated once.
pub(crate) fn estimate_rows(remaining_bytes: usize, first_line_len: usize, ncols: usize) -> usize {
    let per_row = ((first_line_len + 1) * 3 / 4).max(2 * ncols).max(2);
    remaining_bytes / per_row + 16
}

/// Median of the positive differences of a time column, if there is any.
pub(crate) fn median_positive_interval(t: &[f64]) -> Option<f64> {
    let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).filter(|d| *d > 0.0 && d.is_finite()).collect();
    if d.is_empty() {
        return None;
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, f64::total_cmp);
    let upper = *m;
    if d.len() % 2 == 1 {
        Some(upper)
    } else {
        let lower = d[..mid].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Some(0.5 * (lower + upper))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn num(s: &str, dec: u8) -> Option<f64> {
        parse_field(s.as_bytes(), dec)
    }

    #[test]
    fn numbers_point_and_comma_are_exact() {
        assert_eq!(num("10,002768", b','), Some(10.002768));
        assert_eq!(num("-0,15401678", b','), Some(-0.15401678));
        assert_eq!(num("1,4942721e-05", b','), Some(1.4942721e-05));
        assert_eq!(num("-3.9519745769212E-05", b'.'), Some(-3.9519745769212E-05));
        assert_eq!(num("81.9909973144531", b'.'), Some(81.9909973144531));
        assert_eq!(num("41883", b','), Some(41883.0));
        assert_eq!(num("0,0000000000000000E+0", b','), Some(0.0));
        assert_eq!(num("3,906250E-5", b','), Some(3.90625e-5));
        assert_eq!(num(".5", b'.'), Some(0.5));
        assert_eq!(num("5.", b'.'), Some(5.0));
        assert_eq!(num("+2", b'.'), Some(2.0));
        assert_eq!(num("-0", b'.').map(|v| v.is_sign_negative()), Some(true));
        // more digits than the fast path holds, huge and tiny exponents: the slow path
        assert_eq!(num("0,12345678901234567890123", b','), Some("0.12345678901234567890123".parse().unwrap()));
        assert_eq!(num("1e300", b'.'), Some(1e300));
        assert_eq!(num("2,5e-300", b','), Some(2.5e-300));
        assert_eq!(num("123456789012345678901234567890", b'.'), Some(1.2345678901234568e29));
        assert!(num("NaN", b'.').unwrap().is_nan());
        assert_eq!(num("-Inf", b'.'), Some(f64::NEG_INFINITY));
        for bad in ["", "-", "e5", ".", "1,5", "1.2.3", "abc", "1e", "--1", "1x"] {
            assert_eq!(num(bad, b'.'), None, "{bad}");
        }
        assert_eq!(num("1.5", b','), None);
    }

    #[test]
    fn eight_digit_blocks_and_digit_counts_match_std() {
        // fraction lengths around the 8-digit SWAR step and the 19-digit exactness limit
        for frac in 0..=24usize {
            for int in ["0", "7", "-12", "4096", "1234567890"] {
                let digits: String = (0..frac).map(|k| char::from(b'0' + ((k * 7 + 3) % 10) as u8)).collect();
                for tail in ["", "e-5", "E+3", "\t"] {
                    let s = if frac == 0 { format!("{int}.{tail}") } else { format!("{int}.{digits}{tail}") };
                    let tok = s.trim_end_matches('\t');
                    let expect: f64 = tok.parse().unwrap();
                    let (v, end) = scan_number(s.as_bytes(), 0, b'.').unwrap();
                    assert_eq!((v, end), (expect, tok.len()), "{s}");
                    let c = s.replace('.', ",");
                    assert_eq!(scan_number(c.as_bytes(), 0, b',').map(|r| r.0), Some(expect), "{c}");
                }
            }
        }
        // a digit run interrupted inside an 8-byte window
        assert_eq!(scan_number(b"0.1234x678", 0, b'.'), Some((0.1234, 6)));
        assert_eq!(scan_number(b"0.12345678\t1", 0, b'.'), Some((0.12345678, 10)));
    }

    #[test]
    fn numbers_within_a_row_match_std() {
        // the last fraction digits are read eight bytes at a time where the row goes on
        for frac in 0..=24usize {
            for int in ["0", "-7", "12", "-4096"] {
                let digits: String = (0..frac).map(|k| char::from(b'0' + ((k * 7 + 3) % 10) as u8)).collect();
                for tail in ["", "e-5", "E+3"] {
                    let tok = format!("{int}.{digits}{tail}");
                    let expect: f64 = tok.parse().unwrap();
                    for rest in ["\t0.5\t-1\r\n", "\r\n0.25\t1", " ;12345678", "x1234567"] {
                        let row = format!("{tok}{rest}");
                        assert_eq!(scan_number(row.as_bytes(), 0, b'.'), Some((expect, tok.len())), "{row:?}");
                        let comma = row.replacen('.', ",", 1);
                        assert_eq!(scan_number(comma.as_bytes(), 0, b','), Some((expect, tok.len())), "{comma:?}");
                    }
                }
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn any_decimal_within_a_row_matches_std(
            tok in "-?[0-9]{1,7}\\.[0-9]{0,18}([eE][-+]?[0-9]{1,3})?",
            rest in "[\t ;\r\nx.e0-9-]{0,12}",
        ) {
            let expect: f64 = tok.parse().unwrap();
            let row = format!("{tok}\t{rest}");
            proptest::prop_assert_eq!(scan_number(row.as_bytes(), 0, b'.'), Some((expect, tok.len())));
        }
    }

    #[test]
    fn printed_f32_and_f64_match_std() {
        // what MTS 793 (float32, 8 digits) and TestSuite (15 digits) print, against the standard library
        let mut x: u64 = 0x2545F4914F6CDD1D;
        for _ in 0..100_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let mag = 10f64.powi(((x >> 56) % 12) as i32 - 6);
            let v = ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * mag;
            for s in [
                format!("{}", v as f32),
                format!("{:.8}", v as f32),
                format!("{:e}", v as f32),
                format!("{:.15}", v),
                format!("{v:e}"),
                format!("{v}"),
            ] {
                let expect: f64 = s.parse().unwrap();
                assert_eq!(num(&s, b'.'), Some(expect), "{s}");
                assert_eq!(num(&s.replace('.', ","), b','), Some(expect), "{s}");
            }
        }
    }

    #[test]
    fn float32_printed_time_stamps_parse_as_printed() {
        // float32 stalls/steps: every printed decimal must come back as the nearest f64
        for s in ["82.0009994506836", "82.0110015869141", "10.01058", "100.00277", "0.000250"] {
            let expect: f64 = s.parse().unwrap();
            assert_eq!(num(s, b'.'), Some(expect), "{s}");
            assert_eq!(num(&s.replace('.', ","), b','), Some(expect), "{s}");
        }
    }

    #[test]
    fn random_decimals_match_std() {
        // deterministic pseudo-random decimal strings against the standard library
        let mut x: u64 = 0x9E3779B97F4A7C15;
        for _ in 0..20000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let mant = x % 10_000_000_000_000_000;
            let frac_digits = (x >> 40) % 18;
            let exp = ((x >> 50) % 40) as i64 - 20;
            let mut s = mant.to_string();
            if frac_digits as usize > 0 && (frac_digits as usize) < s.len() {
                s.insert(s.len() - frac_digits as usize, '.');
            }
            if x & 1 == 1 {
                s = format!("{s}e{exp}");
            }
            let expect: f64 = s.parse().unwrap();
            assert_eq!(num(&s, b'.'), Some(expect), "{s}");
        }
    }

    #[test]
    fn rows_with_padding_crlf_and_faults() {
        let buf = b"1,5\t2\t\t\r\n-3\t4,25e1\r\nTime\tX\r\n";
        let mut cur = Cursor::new(buf);
        let mut cols = vec![Vec::new(), Vec::new()];
        let fmt = NumFmt { sep: Sep::Tab, dec: b',' };
        assert!(matches!(read_rows(&mut cur, fmt, &mut cols), Ok(Stop::NotData)));
        assert_eq!(cols, vec![vec![1.5, -3.0], vec![2.0, 42.5]]);
        assert_eq!(cur.line, 3);
        let buf = b"1\t2\n3\t4\n5\tx\n";
        let mut cur = Cursor::new(buf);
        let mut cols = vec![Vec::new(), Vec::new()];
        let fault = read_rows(&mut cur, NumFmt { sep: Sep::Tab, dec: b'.' }, &mut cols).unwrap_err();
        assert_eq!(fault.line, 3);
        assert_eq!(cols, vec![vec![1.0, 3.0], vec![2.0, 4.0]]);
        let msg = fault.message(buf, 2, NumFmt { sep: Sep::Tab, dec: b'.' });
        assert_eq!(msg, "expected 2 numeric fields separated by tabs, decimal point, found `x` in field 2");
        let buf = b"1 2  3\n4\t5 6";
        let mut cur = Cursor::new(buf);
        let mut cols = vec![Vec::new(), Vec::new(), Vec::new()];
        assert!(matches!(read_rows(&mut cur, NumFmt { sep: Sep::Whitespace, dec: b'.' }, &mut cols), Ok(Stop::End)));
        assert_eq!(cols[2], vec![3.0, 6.0]);
        let buf = b"1;2;3\n";
        let mut cur = Cursor::new(buf);
        let mut cols = vec![Vec::new(), Vec::new()];
        let f = read_rows(&mut cur, NumFmt { sep: Sep::Semicolon, dec: b',' }, &mut cols).unwrap_err();
        assert!(matches!(f.kind, RowFaultKind::TooMany));
    }

    #[test]
    fn encodings_and_line_ends() {
        let t = decode(b"\xEF\xBB\xBFa\r\nb\r\n");
        assert_eq!((t.encoding, t.line_ending, t.had_bom), (Encoding::Utf8Bom, LineEnding::Crlf, true));
        let t = decode(b"L\xE4nge\n");
        assert_eq!(t.encoding, Encoding::Latin1);
        assert_eq!(to_string(b"L\xE4nge", t.encoding), "Länge");
        assert_eq!(to_string(b"\x80", Encoding::Latin1), "€"); // cp1252, not ISO-8859-1
        let t = decode("Länge\n".as_bytes());
        assert_eq!((t.encoding, t.line_ending), (Encoding::Utf8, LineEnding::Lf));
        let t = decode(b"a\rb\r");
        assert_eq!(t.line_ending, LineEnding::Cr);
        assert_eq!(&*t.body, b"a\nb\n");
    }

    #[test]
    fn quoted_fields_are_unquoted_line_by_line() {
        assert_eq!(
            unquote(b"\"a;b\";\"1,5\"\n\"\"\n\"say \"\"x\"\"\";\"2\"\n\"open\n3"),
            b"a;b;1,5\n\nsay \"x\";2\nopen\n3"
        );
        assert!(is_quoted(b"\n\"Test: x\"\n\"\"\n\"t\";\"f\"\n\"0\";\"1\"\n"));
        // a quoted names row over unquoted numbers is a plain table
        assert!(!is_quoted(b"\"Time (s)\",\"Force [kN]\"\n0,1.5\n"));
        assert!(!is_quoted(b"Time\tForce\n0\t1\n"));
        // quoted data rows under a preamble and header that are not (Instron Bluehill)
        let bluehill =
            "Length;\"30,00000\";mm\n\nTime;Load\n(s);(N)\n\"0,00000\";\"0,03241\"\n\"0,10000\";\"0,30490\"\r\n\n";
        assert!(is_quoted(bluehill.as_bytes()));
        assert_eq!(
            unquote(bluehill.as_bytes()),
            b"Length;30,00000;mm\n\nTime;Load\n(s);(N)\n0,00000;0,03241\n0,10000;0,30490\r\n\n"
        );
        // one quoted row is no quoting of the data
        assert!(!is_quoted(b"Time;Load\n0;1\n\"2\";\"3\"\n"));
        // commas between fields and in the numbers: the separators become semicolons
        assert_eq!(unquote(b"\"t\",\"f\"\n\"0,5\",\"-1,25E-01\"\n"), b"t;f\n0,5;-1,25E-01\n");
        assert_eq!(unquote(b"\"t\",\"f\"\n\"0.5\",\"1.25\"\n"), b"t,f\n0.5,1.25\n");
        let t = decode(b"\"t\";\"f\"\r\n\"0\";\"1,5\"\r\n");
        assert!(t.unquoted);
        assert_eq!(&*t.body, b"t;f\r\n0;1,5\r\n");
    }

    #[test]
    fn sample_interval_from_float32_steps() {
        // 100 Hz printed as float32 near 82 s: intervals alternate 0.0100021 / 0.0099945
        let t = [81.9909973144531, 82.0009994506836, 82.0110015869141, 82.0210037231445, 82.0309982299805];
        let dt = sample_interval(&t).unwrap();
        assert!((dt - (t[4] - t[0]) / 4.0).abs() < 1e-15, "{dt}");
        // a gap between blocks and a stall do not move it
        let t = [0.0, 1.0, 2.0, 2.0, 3.0, 50.0, 51.0];
        assert_eq!(sample_interval(&t), Some(1.0));
    }

    #[test]
    fn median_interval() {
        assert_eq!(median_positive_interval(&[0.0, 1.0, 3.0, 3.0, 4.0]), Some(1.0));
        assert_eq!(median_positive_interval(&[0.0, 1.0, 3.0, 6.0]), Some(2.0));
        assert_eq!(median_positive_interval(&[1.0]), None);
    }
}
