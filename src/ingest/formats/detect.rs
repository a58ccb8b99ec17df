//! Layout detection from content (never from the file name): signature lines, header keys,
//! and the structure of the first lines decide which reader gets the file.

use super::Layout;
use super::blocks::Fail;
use super::mts793;
use super::text::{self, Cursor, Text};

/// Decide the layout of a decoded file, or say why it is not a file any reader can take.
pub(crate) fn detect(t: &Text<'_>) -> Result<Layout, Fail> {
    let body: &[u8] = &t.body;
    if body.starts_with(&[0xFF, 0xFE]) || body.starts_with(&[0xFE, 0xFF]) {
        return Err(Fail::file(
            "UTF-16 text is not supported: expected UTF-8 or Latin-1/cp1252 text (export as ANSI or UTF-8)",
        ));
    }
    if text::is_blank(body) {
        return Err(Fail::file(if t.had_bom {
            "empty file: it holds only a UTF-8 byte-order mark, no header and no data"
        } else if body.is_empty() {
            "empty file: no header and no data"
        } else {
            "empty file: only white space, no header and no data"
        }));
    }
    if let Some((off, b)) = text::binary_byte(body) {
        let line = 1 + body[..off].iter().filter(|&&c| c == b'\n').count();
        return Err(Fail::at(
            line,
            format!(
                "not a text file: control byte 0x{b:02X} at byte {}; expected text lines",
                off + if t.had_bom { 3 } else { 0 }
            ),
        ));
    }
    let mut cur = Cursor::new(body);
    cur.skip_blank();
    let first_pos = cur.pos;
    let Some((_, first)) = cur.next_line() else { return Err(Fail::file("empty file")) };
    let first = text::trim(first);
    if first.starts_with(b"LabVIEW Measurement") {
        return Ok(Layout::Lvm);
    }
    if first.starts_with(b"MTS") && first.contains(&b'|') {
        return Ok(Layout::Mts793);
    }
    let mut probe = Cursor::new(body);
    probe.pos = first_pos;
    for _ in 0..12 {
        let Some((_, l)) = probe.next_line() else { break };
        let l = text::trim(l);
        // English and German TestSuite preambles
        let preamble: [&[u8]; 5] = [b"File Path:", b"Test Run:", b"Test:", b"Dateipfad:", b"Testlauf:"];
        if preamble.iter().any(|p| l.starts_with(p)) {
            return Ok(Layout::TestSuite);
        }
        if text::numeric_line(l).is_some() {
            break;
        }
    }
    if text::numeric_line(first).is_some() {
        return Ok(Layout::EncoderText);
    }
    if mts793::find_tag_line(body, t.encoding, 200).is_some() {
        return Ok(Layout::Mts793);
    }
    Ok(Layout::Plain)
}
