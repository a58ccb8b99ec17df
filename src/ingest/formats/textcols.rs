//! Plain tables whose rows hold text columns among the numbers (a fatigue export's
//! `9.25,0.00005,"Qualified",,0.00,"Cycle 1"`): those columns, and the ones empty on every row
//! looked at, are left out of the rows and of the header rows above them before the table is read.
//!
//! Only tried where the table could not be read as it is; lines stay where they were, so every
//! line number is the file's, and a text field turning up later in a kept column is an error there.

use super::text;

/// A body with its text and empty columns left out, and what to tell of it.
pub(crate) struct Rewritten {
    pub body: Vec<u8>,
    /// Names of the columns left out for their text.
    pub text_columns: Vec<String>,
    /// Names of the columns left out because they were empty.
    pub empty_columns: Vec<String>,
}

/// Rows looked at to tell a column of numbers from one of text.
const PROBE_ROWS: usize = 50;

/// Non-blank lines searched for the first row of the table.
const SEARCH_LINES: usize = 200;

/// The fields of `line` between separators `sep` outside double quotes, not trimmed.
fn fields(line: &[u8], sep: u8) -> Vec<&[u8]> {
    let mut out = Vec::new();
    let mut start = 0;
    let mut quoted = false;
    for (i, &b) in line.iter().enumerate() {
        if b == b'"' {
            quoted = !quoted;
        } else if b == sep && !quoted {
            out.push(&line[start..i]);
            start = i + 1;
        }
    }
    out.push(&line[start..]);
    out
}

/// A field without white space around it and without the double quotes around that.
fn bare(field: &[u8]) -> &[u8] {
    let t = text::trim(field);
    match t {
        [b'"', inner @ .., b'"'] => text::trim(inner),
        _ => t,
    }
}

/// What a column holds on the rows looked at, mostly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Column {
    Numbers,
    Text,
    Empty,
}

/// Does the row hold numbers and text fields side by side?
fn mixes_text_and_numbers(line: &[u8]) -> bool {
    let Some(sep) = text::row_separator(line) else { return false };
    let f: Vec<&[u8]> = fields(line, sep).into_iter().map(bare).collect();
    f.iter().any(|x| text::is_number_any_mark(x)) && f.iter().any(|x| !x.is_empty() && !text::is_number_any_mark(x))
}

/// The body with the text and empty columns left out, where its rows mix text and numbers, there
/// is such a column, and at least two columns of numbers remain; `None` otherwise.
pub(crate) fn rewrite(body: &[u8]) -> Option<Rewritten> {
    let lines: Vec<(&[u8], &[u8])> = text::lines_with_ends(body).collect();
    let first = lines
        .iter()
        .enumerate()
        .filter(|(_, (l, _))| !text::is_blank(l))
        .take(SEARCH_LINES)
        .find(|(_, (l, _))| mixes_text_and_numbers(l))?
        .0;
    let sep = text::row_separator(lines[first].0)?;
    let width = fields(lines[first].0, sep).len();
    let rows: Vec<Vec<&[u8]>> =
        lines[first..].iter().map(|(l, _)| fields(l, sep)).filter(|f| f.len() == width).take(PROBE_ROWS).collect();
    let kinds: Vec<Column> = (0..width)
        .map(|k| {
            // Text where most values are (a stray `n/a` in a column of numbers stays, and is an
            // error on its line).
            let values: Vec<&[u8]> = rows.iter().map(|r| bare(r[k])).filter(|v| !v.is_empty()).collect();
            let numbers = values.iter().filter(|v| text::is_number_any_mark(v)).count();
            if values.is_empty() {
                Column::Empty
            } else if 2 * numbers >= values.len() {
                Column::Numbers
            } else {
                Column::Text
            }
        })
        .collect();
    let numbers = kinds.iter().filter(|k| **k == Column::Numbers).count();
    if numbers < 2 || numbers == width {
        return None;
    }
    // The names row: the last non-blank line above the rows with as many fields.
    let names: Vec<String> = lines[..first]
        .iter()
        .rev()
        .find(|(l, _)| !text::is_blank(l))
        .map(|(l, _)| fields(l, sep))
        .filter(|f| f.len() == width)
        .map(|f| f.iter().map(|n| String::from_utf8_lossy(bare(n)).into_owned()).collect())
        .unwrap_or_else(|| (1..=width).map(|k| format!("column {k}")).collect());
    let named = |kind: Column| -> Vec<String> {
        kinds.iter().zip(&names).filter(|(k, _)| **k == kind).map(|(_, n)| n.clone()).collect()
    };
    // Kept numbers with decimal commas between commas (`"0,5",...`): semicolons between them.
    let decimal_commas =
        rows.iter().any(|r| r.iter().zip(&kinds).any(|(v, k)| *k == Column::Numbers && bare(v).contains(&b',')));
    let out_sep = if sep == b',' && decimal_commas { b';' } else { sep };
    let mut out = Vec::with_capacity(body.len());
    for (i, (l, end)) in lines.iter().enumerate() {
        let f = fields(l, sep);
        if f.len() == width && (i >= first || !text::is_blank(l)) {
            let kept: Vec<&[u8]> =
                f.iter().zip(&kinds).filter(|(_, k)| **k == Column::Numbers).map(|(v, _)| bare(v)).collect();
            out.extend_from_slice(&kept.join(&out_sep));
        } else {
            out.extend_from_slice(l);
        }
        out.extend_from_slice(end);
    }
    Some(Rewritten { body: out, text_columns: named(Column::Text), empty_columns: named(Column::Empty) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_and_empty_columns_are_left_out_of_the_header_and_the_rows() {
        let body = b"Test A617\r\n\"Stress Mpa\",\"Strain\",\"Qual State\",\"Qual Exceptions\",\"Elapsed Time Sec\",\"Cycle Label\"\r\n\
            9.25,0.00005,\"Qualified\",,0.00,\"Cycle 1\"\r\n16.95,0.00010,\"Qualified, once\",,0.06,\"Cycle 1\"\r\n";
        let r = rewrite(body).expect("text columns");
        assert_eq!(
            String::from_utf8(r.body).unwrap(),
            "Test A617\r\nStress Mpa,Strain,Elapsed Time Sec\r\n9.25,0.00005,0.00\r\n16.95,0.00010,0.06\r\n"
        );
        assert_eq!(r.text_columns, ["Qual State", "Cycle Label"]);
        assert_eq!(r.empty_columns, ["Qual Exceptions"]);
        // numbers alone, or one column of numbers left: nothing to do
        assert!(rewrite(b"t,x\n0,1\n1,2\n").is_none());
        // decimal commas in quoted numbers between commas: semicolons between the kept fields
        let r = rewrite(b"t,x,q,f\n\"0,5\",\"1,25\",\"ok\",2\n").expect("text column");
        assert_eq!(String::from_utf8(r.body).unwrap(), "t;x;f\n0,5;1,25;2\n");
        assert!(rewrite(b"t,x\n0,ok\n1,ok\n").is_none());
        // a stray word in columns of numbers: no column to leave out
        assert!(rewrite(b"t,x,y\n0,n/a,1\n1,2,3\n2,3,4\n").is_none());
    }
}
