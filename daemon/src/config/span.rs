//! Finding keys and lines in the parsed document (toml's spans) for the error messages.

use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// The dotted key a `duplicate key` syntax error points at: the key written at `span`, under
/// the last `[table]` or `[[array]]` header before it.
pub(super) fn duplicate_key_at(text: &str, span: std::ops::Range<usize>) -> String {
    let start = span.start.min(text.len());
    let end = span.end.clamp(start, text.len());
    let raw = text.get(start..end).unwrap_or("");
    let name = raw
        .split(['=', '\n'])
        .next()
        .unwrap_or("")
        .trim()
        .trim_matches(['[', ']'])
        .trim();
    let before = text.get(..start).unwrap_or("");
    // The key's own header line (a duplicated [table]) is not its parent.
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let header = text[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| {
            l.trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim()
                .to_string()
        });
    let in_header = text[line_start..].trim_start().starts_with('[');
    match header {
        Some(h) if !h.is_empty() && !in_header && !name.is_empty() => format!("{h}.{name}"),
        _ => name.to_string(),
    }
}

pub(super) fn missing_field(msg: &str) -> Option<&str> {
    let rest = msg.strip_prefix("missing field `")?;
    rest.split('`').next()
}

/// 1-based line and column (in characters) of byte offset `pos`.
pub(super) fn line_col(text: &str, pos: usize) -> (usize, usize) {
    let pos = pos.min(text.len());
    let before = text.get(..pos).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// The dotted key whose key or value contains byte offset `pos` (deepest match).
pub(super) fn key_at(table: &DeTable<'_>, pos: usize) -> String {
    find_in_table(table, pos).unwrap_or_default()
}

fn find_in_table(table: &DeTable<'_>, pos: usize) -> Option<String> {
    for (k, v) in table.iter() {
        let name: &str = k.get_ref();
        let here = k.span().contains(&pos) || v.span().contains(&pos);
        // A `[table]` header's span does not cover the keys under it, so tables and arrays of
        // tables are searched even when their own span does not contain pos.
        match find_in_value(v.get_ref(), pos) {
            Some(rest) => return Some(format!("{name}{rest}")),
            None if here => return Some(name.to_string()),
            None => {}
        }
    }
    None
}

/// The key path inside `v` (starting with `.` or `[i]`) that contains pos.
fn find_in_value(v: &DeValue<'_>, pos: usize) -> Option<String> {
    match v {
        DeValue::Table(t) => find_in_table(t, pos).map(|p| format!(".{p}")),
        DeValue::Array(a) => {
            for (i, item) in a.iter().enumerate() {
                let inner = find_in_value(item.get_ref(), pos);
                if inner.is_some() || item.span().contains(&pos) {
                    return Some(format!("[{}]{}", i + 1, inner.unwrap_or_default()));
                }
            }
            None
        }
        _ => None,
    }
}

pub(super) fn lookup<'a, 'i>(t: &'a DeTable<'i>, key: &str) -> Option<&'a Spanned<DeValue<'i>>> {
    t.iter()
        .find(|(k, _)| k.get_ref().as_ref() == key)
        .map(|(_, v)| v)
}
