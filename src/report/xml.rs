//! A tiny XML well-formedness checker and structural summary, for the report's SVG and its
//! XHTML-style index: tags balanced, attributes quoted and unique, entities known.

use std::collections::BTreeMap;

/// What a well-formed document holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct XmlSummary {
    /// Root element name.
    pub root: String,
    /// Number of elements by name.
    pub elements: BTreeMap<String, usize>,
    /// Text content of every element that has non-blank text, trimmed and unescaped, in order.
    pub texts: Vec<String>,
    /// Every attribute as `(element, attribute, unescaped value)`, in order.
    pub attributes: Vec<(String, String, String)>,
}

impl XmlSummary {
    pub fn count(&self, element: &str) -> usize {
        self.elements.get(element).copied().unwrap_or(0)
    }
    pub fn has_text(&self, text: &str) -> bool {
        self.texts.iter().any(|t| t == text)
    }
    pub fn has_text_containing(&self, part: &str) -> bool {
        self.texts.iter().any(|t| t.contains(part))
    }
    /// Values of `attr` on elements `element`.
    pub fn attr_values(&self, element: &str, attr: &str) -> Vec<&str> {
        self.attributes.iter().filter(|(e, a, _)| e == element && a == attr).map(|(_, _, v)| v.as_str()).collect()
    }
}

/// Why a document is not well-formed (byte offset and line).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}: {message}")]
pub struct XmlError {
    pub line: usize,
    pub message: String,
}

fn is_name_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | ':')
}

fn unescape(s: &str, line: usize) -> Result<String, XmlError> {
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(i) = rest.find('&') {
        out.push_str(&rest[..i]);
        let after = &rest[i + 1..];
        let end = after.find(';').ok_or_else(|| XmlError {
            line,
            message: format!("`&` without `;` in `{}`", &rest[i..rest.len().min(i + 20)]),
        })?;
        let ent = &after[..end];
        let ch = match ent {
            "amp" => '&',
            "lt" => '<',
            "gt" => '>',
            "quot" => '"',
            "apos" => '\'',
            _ if ent.starts_with("#x") => u32::from_str_radix(&ent[2..], 16)
                .ok()
                .and_then(char::from_u32)
                .ok_or_else(|| XmlError { line, message: format!("bad character reference &{ent};") })?,
            _ if ent.starts_with('#') => ent[1..]
                .parse::<u32>()
                .ok()
                .and_then(char::from_u32)
                .ok_or_else(|| XmlError { line, message: format!("bad character reference &{ent};") })?,
            _ => {
                return Err(XmlError { line, message: format!("unknown entity &{ent};") });
            }
        };
        out.push(ch);
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// Check that `doc` is well-formed XML (a `<!DOCTYPE html>` is allowed) and summarise it.
pub fn check(doc: &str) -> Result<XmlSummary, XmlError> {
    let mut sum = XmlSummary::default();
    let mut stack: Vec<(String, String)> = Vec::new(); // (name, text so far)
    let mut i = 0;
    let b = doc.as_bytes();
    let line_at = |pos: usize| doc[..pos].matches('\n').count() + 1;
    let mut seen_root = false;
    while i < b.len() {
        if b[i] != b'<' {
            let j = doc[i..].find('<').map_or(b.len(), |k| i + k);
            let text = &doc[i..j];
            let un = unescape(text, line_at(i))?;
            match stack.last_mut() {
                Some((_, t)) => t.push_str(&un),
                None if !text.trim().is_empty() => {
                    return Err(XmlError { line: line_at(i), message: "text outside the root element".into() });
                }
                None => {}
            }
            i = j;
            continue;
        }
        let rest = &doc[i..];
        if rest.starts_with("<?") {
            let end =
                rest.find("?>").ok_or_else(|| XmlError { line: line_at(i), message: "unterminated `<?`".into() })?;
            i += end + 2;
        } else if rest.starts_with("<!--") {
            let end = rest
                .find("-->")
                .ok_or_else(|| XmlError { line: line_at(i), message: "unterminated comment".into() })?;
            i += end + 3;
        } else if rest.starts_with("<!DOCTYPE") || rest.starts_with("<!doctype") {
            let end =
                rest.find('>').ok_or_else(|| XmlError { line: line_at(i), message: "unterminated DOCTYPE".into() })?;
            i += end + 1;
        } else if let Some(r) = rest.strip_prefix("</") {
            let end =
                r.find('>').ok_or_else(|| XmlError { line: line_at(i), message: "unterminated end tag".into() })?;
            let name = r[..end].trim();
            match stack.pop() {
                Some((open, text)) if open == name => {
                    let t = text.trim();
                    if !t.is_empty() {
                        sum.texts.push(t.split_whitespace().collect::<Vec<_>>().join(" "));
                    }
                }
                Some((open, _)) => {
                    return Err(XmlError { line: line_at(i), message: format!("`</{name}>` closes `<{open}>`") });
                }
                None => {
                    return Err(XmlError { line: line_at(i), message: format!("`</{name}>` without an open element") });
                }
            }
            i += 2 + end + 1;
        } else {
            // Start tag.
            let line = line_at(i);
            let end = rest.find('>').ok_or_else(|| XmlError { line, message: "unterminated start tag".into() })?;
            let inner = &rest[1..end];
            let (inner, self_closing) = match inner.strip_suffix('/') {
                Some(s) => (s, true),
                None => (inner, false),
            };
            if inner.contains('<') {
                return Err(XmlError { line, message: "`<` inside a tag".into() });
            }
            let name_end = inner.find(|c: char| !is_name_char(c)).unwrap_or(inner.len());
            let name = &inner[..name_end];
            if name.is_empty() {
                return Err(XmlError { line, message: "tag without a name".into() });
            }
            if stack.is_empty() {
                if seen_root {
                    return Err(XmlError { line, message: format!("second root element `<{name}>`") });
                }
                seen_root = true;
                sum.root = name.to_string();
            }
            // Attributes: name="value" or name='value', each once.
            let mut a = inner[name_end..].trim_start();
            let mut names = Vec::new();
            while !a.is_empty() {
                let eq = a.find('=').ok_or_else(|| XmlError {
                    line,
                    message: format!("attribute without a value in `<{name}>`: `{a}`"),
                })?;
                let an = a[..eq].trim();
                if an.is_empty() || !an.chars().all(is_name_char) {
                    return Err(XmlError { line, message: format!("bad attribute name `{an}` in `<{name}>`") });
                }
                let v = a[eq + 1..].trim_start();
                let q = v
                    .chars()
                    .next()
                    .filter(|c| *c == '"' || *c == '\'')
                    .ok_or_else(|| XmlError { line, message: format!("unquoted attribute `{an}` in `<{name}>`") })?;
                let close = v[1..]
                    .find(q)
                    .ok_or_else(|| XmlError { line, message: format!("unterminated attribute `{an}`") })?;
                let raw = &v[1..1 + close];
                if names.contains(&an) {
                    return Err(XmlError { line, message: format!("attribute `{an}` twice in `<{name}>`") });
                }
                names.push(an);
                sum.attributes.push((name.to_string(), an.to_string(), unescape(raw, line)?));
                a = v[close + 2..].trim_start();
            }
            *sum.elements.entry(name.to_string()).or_insert(0) += 1;
            if !self_closing {
                stack.push((name.to_string(), String::new()));
            }
            i += end + 1;
        }
    }
    if let Some((open, _)) = stack.last() {
        return Err(XmlError { line: line_at(doc.len()), message: format!("`<{open}>` is never closed") });
    }
    if !seen_root {
        return Err(XmlError { line: 1, message: "no root element".into() });
    }
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_and_summarises() {
        let s =
            check("<?xml version=\"1.0\"?>\n<svg a=\"1\"><g><text x='2'>A &amp; B</text></g><line/></svg>").unwrap();
        assert_eq!(s.root, "svg");
        assert_eq!(s.count("text"), 1);
        assert_eq!(s.count("line"), 1);
        assert!(s.has_text("A & B"));
        assert_eq!(s.attr_values("text", "x"), vec!["2"]);
    }

    #[test]
    fn rejects_broken_documents() {
        for bad in [
            "<svg><g></svg>",
            "<svg>",
            "<svg a=1></svg>",
            "<svg a=\"1\" a=\"2\"></svg>",
            "<svg>&nbsp;</svg>",
            "<svg></svg><svg></svg>",
            "<svg><text>a < b</text></svg>",
            "text",
        ] {
            assert!(check(bad).is_err(), "{bad}");
        }
    }
}
