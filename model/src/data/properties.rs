//! Java `.properties` files as `java.util.Properties.load` reads them: `#`/`!` comments, `=`, `:`
//! or whitespace separators, backslash line continuations (leading blanks of the next line
//! dropped), `\t \n \r \f`, `\uXXXX` (surrogate pairs joined) and `\x` → `x` escapes.
//!
//! Bytes are decoded as UTF-8 when valid, else ISO-8859-1 (what Java 9+ resource bundles do;
//! three of the five Sweet Home 3D catalogs are ISO-8859-1, with `©` as byte 0xA9).

use std::collections::HashMap;

use super::error::DataError;

/// UTF-8 when the bytes are valid UTF-8, else ISO-8859-1 (every byte one char).
pub fn decode_text(bytes: &[u8]) -> String {
    match std::str::from_utf8(bytes) {
        Ok(s) => s.to_owned(),
        Err(_) => bytes.iter().map(|&b| char::from(b)).collect(),
    }
}

/// A parsed `.properties` file: key/value pairs in file order, the last of a repeated key winning
/// in [`Properties::get`].
#[derive(Debug, Clone, Default)]
pub struct Properties {
    pairs: Vec<(String, String)>,
    index: HashMap<String, usize>,
}

impl Properties {
    /// Parses text (already decoded; see [`decode_text`]).
    pub fn parse(text: &str) -> Result<Self, DataError> {
        let mut props = Properties::default();
        for (line, logical) in logical_lines(text) {
            let (key, value) = split_key_value(&logical, line)?;
            props.insert(key, value);
        }
        Ok(props)
    }

    /// Parses raw bytes (UTF-8, else ISO-8859-1).
    pub fn parse_bytes(bytes: &[u8]) -> Result<Self, DataError> {
        Self::parse(&decode_text(bytes))
    }

    fn insert(&mut self, key: String, value: String) {
        match self.index.get(&key) {
            Some(&i) => self.pairs[i].1 = value,
            None => {
                self.index.insert(key.clone(), self.pairs.len());
                self.pairs.push((key, value));
            }
        }
    }

    /// The value of a key.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.index.get(key).map(|&i| self.pairs[i].1.as_str())
    }

    /// All pairs, in order of first appearance.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &str)> {
        self.pairs.iter().map(|(k, v)| (k.as_str(), v.as_str()))
    }

    /// Number of distinct keys.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// No keys.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }
}

fn is_blank(c: char) -> bool {
    c == ' ' || c == '\t' || c == '\x0c'
}

/// Logical lines (raw, escapes still in), with the 1-based number of their first natural line.
fn logical_lines(text: &str) -> Vec<(usize, String)> {
    // Natural lines end at \n, \r or \r\n.
    let mut naturals = Vec::new();
    let mut cur = String::new();
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\n' => naturals.push(std::mem::take(&mut cur)),
            '\r' => {
                if chars.peek() == Some(&'\n') {
                    chars.next();
                }
                naturals.push(std::mem::take(&mut cur));
            }
            _ => cur.push(c),
        }
    }
    if !cur.is_empty() {
        naturals.push(cur);
    }
    let mut out = Vec::new();
    let mut i = 0;
    while i < naturals.len() {
        let start = i;
        let first = naturals[i].trim_start_matches(is_blank);
        i += 1;
        if first.is_empty() || first.starts_with('#') || first.starts_with('!') {
            continue;
        }
        let mut logical = String::new();
        let mut piece = first.to_owned();
        loop {
            let trailing = piece.chars().rev().take_while(|&c| c == '\\').count();
            if trailing % 2 == 1 {
                piece.pop();
                logical.push_str(&piece);
                if i < naturals.len() {
                    piece = naturals[i].trim_start_matches(is_blank).to_owned();
                    i += 1;
                    continue;
                }
                break;
            }
            logical.push_str(&piece);
            break;
        }
        out.push((start + 1, logical));
    }
    out
}

/// Splits a logical line into unescaped key and value.
fn split_key_value(logical: &str, line: usize) -> Result<(String, String), DataError> {
    let chars: Vec<char> = logical.chars().collect();
    let mut i = 0;
    let mut key_end = chars.len();
    let mut value_start = chars.len();
    while i < chars.len() {
        let c = chars[i];
        if c == '\\' {
            i += 2;
            continue;
        }
        if c == '=' || c == ':' {
            key_end = i;
            value_start = i + 1;
            break;
        }
        if is_blank(c) {
            key_end = i;
            let mut j = i;
            while j < chars.len() && is_blank(chars[j]) {
                j += 1;
            }
            if j < chars.len() && (chars[j] == '=' || chars[j] == ':') {
                j += 1;
            }
            value_start = j;
            break;
        }
        i += 1;
    }
    let key_end = key_end.min(chars.len());
    let mut v = value_start.min(chars.len());
    while v < chars.len() && is_blank(chars[v]) {
        v += 1;
    }
    let key = unescape(&chars[..key_end], line)?;
    let value = unescape(&chars[v..], line)?;
    Ok((key, value))
}

fn unescape(chars: &[char], line: usize) -> Result<String, DataError> {
    let mut out = String::with_capacity(chars.len());
    let mut pending_high: Option<u16> = None;
    let mut i = 0;
    let flush_high = |out: &mut String, pending: &mut Option<u16>| {
        if pending.take().is_some() {
            out.push(char::REPLACEMENT_CHARACTER);
        }
    };
    while i < chars.len() {
        let c = chars[i];
        if c != '\\' {
            flush_high(&mut out, &mut pending_high);
            out.push(c);
            i += 1;
            continue;
        }
        let Some(&e) = chars.get(i + 1) else {
            // A lone trailing backslash (only possible at the end of the file): Java drops it.
            i += 1;
            continue;
        };
        i += 2;
        if e == 'u' {
            let hex: String = chars.iter().skip(i).take(4).collect();
            if hex.chars().count() != 4 || !hex.chars().all(|h| h.is_ascii_hexdigit()) {
                return Err(DataError::Properties {
                    line,
                    reason: format!("malformed \\uxxxx escape `\\u{hex}`"),
                });
            }
            i += 4;
            let unit = u16::from_str_radix(&hex, 16)
                .map_err(|e| DataError::Properties { line, reason: e.to_string() })?;
            match unit {
                0xD800..=0xDBFF => {
                    flush_high(&mut out, &mut pending_high);
                    pending_high = Some(unit);
                }
                0xDC00..=0xDFFF => match pending_high.take() {
                    Some(high) => {
                        let cp =
                            0x10000 + (((high as u32) - 0xD800) << 10) + ((unit as u32) - 0xDC00);
                        out.push(char::from_u32(cp).unwrap_or(char::REPLACEMENT_CHARACTER));
                    }
                    None => out.push(char::REPLACEMENT_CHARACTER),
                },
                _ => {
                    flush_high(&mut out, &mut pending_high);
                    out.push(char::from_u32(unit as u32).unwrap_or(char::REPLACEMENT_CHARACTER));
                }
            }
            continue;
        }
        flush_high(&mut out, &mut pending_high);
        out.push(match e {
            't' => '\t',
            'n' => '\n',
            'r' => '\r',
            'f' => '\x0c',
            other => other,
        });
    }
    flush_high(&mut out, &mut pending_high);
    Ok(out)
}
