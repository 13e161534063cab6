//! Reading the recorded views: the CSV of tip positions and the views' file, with the line
//! and field of anything malformed.

use super::*;

/// Parses the samples `(x, y, d)` of one CSV text.
pub fn parse_csv(text: &str) -> Result<Vec<[f64; 3]>, CsvError> {
    Ok(parse_views(text)?.into_iter().map(|(v, _)| v).collect())
}

/// One recorded view: `(x, y, d)` and the activity, if the file has that column.
pub type View = ([f64; 3], Option<f64>);

/// Parses the samples `(x, y, d)` of one CSV text with their activity, if it has that column.
pub fn parse_views(text: &str) -> Result<Vec<View>, CsvError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut columns: Option<(usize, [usize; 3])> = None;
    let mut activity_col: Option<usize> = None;
    let mut out = Vec::new();
    // The csv crate reads the records (quoting, CRLF); the header is found here, after any
    // comment lines, so that its columns may come in any order and any case.
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    // The line a record starts on: the reader's position is where it began reading, before
    // the blank and comment lines it skipped (and its own line count does not count them).
    // It counts from the start of the text, so it runs only for a record that is refused.
    let line_at = |p: Option<&csv::Position>| {
        p.map_or(0, |p| {
            let bytes = text.as_bytes();
            let mut at = (p.byte() as usize).min(bytes.len());
            loop {
                match bytes.get(at) {
                    Some(b'\n' | b'\r') => at += 1,
                    Some(b'#') => {
                        at += bytes[at..].iter().position(|&b| b == b'\n').unwrap_or(0) + 1;
                    }
                    _ => break,
                }
            }
            1 + bytes[..at.min(bytes.len())]
                .iter()
                .filter(|&&b| b == b'\n')
                .count()
        })
    };
    for record in reader.records() {
        let record = record.map_err(|e| CsvError {
            line: line_at(e.position()),
            reason: e.to_string(),
        })?;
        let line_no = || line_at(record.position());
        let fields: Vec<&str> = record.iter().collect();
        if fields.iter().all(|f| f.is_empty()) || fields[0].starts_with('#') {
            continue;
        }
        let Some((count, [cx, cy, cd])) = columns else {
            let line = fields.join(",");
            let find = |name: &str| {
                let hits: Vec<usize> = fields
                    .iter()
                    .enumerate()
                    .filter(|(_, f)| f.eq_ignore_ascii_case(name))
                    .map(|(k, _)| k)
                    .collect();
                match hits.as_slice() {
                    [k] => Ok(*k),
                    [] => Err(CsvError {
                        line: line_no(),
                        reason: format!(
                            "header `{line}` lacks the column `{name}` (expected t,x,y,d)"
                        ),
                    }),
                    _ => Err(CsvError {
                        line: line_no(),
                        reason: format!("header `{line}` names the column `{name}` twice"),
                    }),
                }
            };
            find("t")?;
            columns = Some((fields.len(), [find("x")?, find("y")?, find("d")?]));
            activity_col = fields
                .iter()
                .position(|f| f.eq_ignore_ascii_case("activity"));
            continue;
        };
        if fields.len() != count {
            return Err(CsvError {
                line: line_no(),
                reason: format!("expected {count} fields, found {}", fields.len()),
            });
        }
        let mut v = [0.0f64; 3];
        for (slot, (col, name)) in v.iter_mut().zip([(cx, "x"), (cy, "y"), (cd, "d")]) {
            let field = fields.get(col).copied().unwrap_or("");
            *slot = match field.parse::<f64>() {
                Ok(n) if n.is_finite() => n,
                Ok(_) => {
                    return Err(CsvError {
                        line: line_no(),
                        reason: format!("{name} = `{field}` is not finite"),
                    });
                }
                Err(_) => {
                    return Err(CsvError {
                        line: line_no(),
                        reason: format!("{name} = `{field}` is not a number"),
                    });
                }
            };
        }
        let activity = match activity_col {
            None => None,
            Some(col) => {
                let field = fields.get(col).copied().unwrap_or("");
                match field.parse::<f64>() {
                    Ok(a) if (0.0..=1.0).contains(&a) => Some(a),
                    _ => {
                        return Err(CsvError {
                            line: line_no(),
                            reason: format!("activity = `{field}` is not a number in 0..=1"),
                        });
                    }
                }
            }
        };
        out.push((v, activity));
    }
    if columns.is_none() {
        return Err(CsvError {
            line: 1,
            reason: "empty file: expected a header line t,x,y,d".into(),
        });
    }
    Ok(out)
}
