//! The subset of OpenCV's `cv::FileStorage` that stereo calibrations use: top-level scalars
//! and `opencv-matrix` nodes, in YAML (`%YAML:1.0` or `%YAML 1.2`) and in XML.
//!
//! Hand-written because the YAML OpenCV writes is not YAML a general parser reads (the
//! `%YAML:1.0` directive, the `!!opencv-matrix` tag), and the XML is a flat list of elements;
//! both subsets are a few dozen lines. Nested maps and sequences other than a matrix's `data`
//! are skipped, not misread.

extern crate std;

use std::collections::BTreeMap;
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

/// One top-level node.
#[derive(Debug, Clone, PartialEq)]
pub enum Node {
    /// A number.
    Number(f64),
    /// A string (quotes removed).
    Text(String),
    /// A matrix (`rows x cols`, row-major) or a flow sequence of numbers (`rows = 1`).
    Matrix {
        /// Rows.
        rows: usize,
        /// Columns.
        cols: usize,
        /// Row-major values.
        data: Vec<f64>,
    },
}

/// A file that is not a FileStorage document this reader understands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileStorageError {
    /// 1-based line of the problem.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for FileStorageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "line {}: {}", self.line, self.message)
    }
}

impl std::error::Error for FileStorageError {}

fn fail(line: usize, message: impl ToString) -> FileStorageError {
    FileStorageError {
        line,
        message: message.to_string(),
    }
}

/// Parses a FileStorage document, YAML or XML (told apart by its first non-blank character).
pub fn parse(text: &str) -> Result<BTreeMap<String, Node>, FileStorageError> {
    if text.trim_start().starts_with('<') {
        parse_xml(text)
    } else {
        parse_yaml(text)
    }
}

fn number(s: &str, line: usize) -> Result<f64, FileStorageError> {
    let t = s.trim();
    match t {
        ".nan" | ".NaN" => return Ok(f64::NAN),
        ".inf" | ".Inf" | "+.inf" => return Ok(f64::INFINITY),
        "-.inf" | "-.Inf" => return Ok(f64::NEG_INFINITY),
        _ => {}
    }
    t.parse::<f64>()
        .map_err(|_| fail(line, format!("{t:?} is not a number")))
}

fn scalar(s: &str, line: usize) -> Node {
    let t = s.trim();
    match number(t, line) {
        Ok(v) => Node::Number(v),
        Err(_) => Node::Text(t.trim_matches('"').trim_matches('\'').to_string()),
    }
}

fn strip_comment(line: &str) -> &str {
    // A `#` outside quotes starts a comment.
    let mut quoted = false;
    for (i, c) in line.char_indices() {
        match c {
            '"' => quoted = !quoted,
            '#' if !quoted => return &line[..i],
            _ => {}
        }
    }
    line
}

fn matrix_from(
    fields: &BTreeMap<String, (String, usize)>,
    line: usize,
) -> Result<Node, FileStorageError> {
    let get = |k: &str| {
        fields
            .get(k)
            .ok_or_else(|| fail(line, format!("the matrix has no `{k}`")))
    };
    let dim = |k: &str| -> Result<usize, FileStorageError> {
        let (v, l) = get(k)?;
        v.trim()
            .parse::<usize>()
            .map_err(|_| fail(*l, format!("{k} = {v:?} is not a count")))
    };
    let (rows, cols) = (dim("rows")?, dim("cols")?);
    let (dt, dt_line) = get("dt")?;
    // One channel only: a multi-channel matrix (e.g. `2d`) is not a calibration matrix.
    if !matches!(dt.trim(), "d" | "f" | "i" | "u" | "s" | "w" | "c" | "h") {
        return Err(fail(
            *dt_line,
            format!("dt = {dt:?}: a one-channel type (d, f, i, u, s, w, c)"),
        ));
    }
    let (raw, data_line) = get("data")?;
    let data = raw
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|s| !s.is_empty())
        .map(|s| number(s, *data_line))
        .collect::<Result<Vec<_>, _>>()?;
    if data.len() != rows * cols {
        return Err(fail(
            *data_line,
            format!(
                "the matrix is {rows} x {cols} but its data has {} values",
                data.len()
            ),
        ));
    }
    Ok(Node::Matrix { rows, cols, data })
}

fn parse_yaml(text: &str) -> Result<BTreeMap<String, Node>, FileStorageError> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = BTreeMap::new();
    let mut i = 0;
    if !lines
        .iter()
        .find(|l| !l.trim().is_empty())
        .is_some_and(|l| l.trim_start().starts_with("%YAML"))
    {
        return Err(fail(1, "a FileStorage YAML file starts with %YAML"));
    }
    while i < lines.len() {
        let n = i + 1;
        let raw = strip_comment(lines[i]);
        i += 1;
        let t = raw.trim_end();
        if t.trim().is_empty() || t.starts_with('%') || t.trim() == "---" || t.trim() == "..." {
            continue;
        }
        if t.starts_with(' ') || t.starts_with('\t') || t.starts_with('-') {
            // Inside a node this reader skips.
            continue;
        }
        let Some((key, value)) = t.split_once(':') else {
            return Err(fail(n, format!("{t:?} is not `key: value`")));
        };
        let key = key.trim().trim_matches('"').to_string();
        let value = value.trim();
        if value.contains("opencv-matrix") {
            // The indented fields that follow; `data` may run over several lines.
            let mut fields = BTreeMap::new();
            while i < lines.len() {
                let l = strip_comment(lines[i]);
                if !(l.starts_with(' ') || l.starts_with('\t') || l.trim().is_empty()) {
                    break;
                }
                let ln = i + 1;
                i += 1;
                let Some((k, v)) = l.trim().split_once(':') else {
                    continue;
                };
                let mut v = v.trim().to_string();
                if v.starts_with('[') {
                    while !v.contains(']') && i < lines.len() {
                        v.push(' ');
                        v.push_str(strip_comment(lines[i]).trim());
                        i += 1;
                    }
                    if !v.contains(']') {
                        return Err(fail(ln, "the matrix data has no closing ]"));
                    }
                    v = v.trim_start_matches('[').trim_end_matches(']').to_string();
                }
                fields.insert(k.trim().to_string(), (v, ln));
            }
            out.insert(key, matrix_from(&fields, n)?);
        } else if let Some(rest) = value.strip_prefix('[') {
            // A flow sequence of numbers (e.g. `imageSize: [ 640, 480 ]`).
            let mut v = rest.to_string();
            while !v.contains(']') && i < lines.len() {
                v.push(' ');
                v.push_str(strip_comment(lines[i]).trim());
                i += 1;
            }
            let inner = v.trim_end_matches(']');
            let data = inner
                .split(',')
                .filter(|s| !s.trim().is_empty())
                .map(|s| number(s, n))
                .collect::<Result<Vec<_>, _>>();
            if let Ok(data) = data {
                out.insert(
                    key,
                    Node::Matrix {
                        rows: 1,
                        cols: data.len(),
                        data,
                    },
                );
            }
        } else if !value.is_empty() && !value.starts_with('!') && !value.starts_with('{') {
            out.insert(key, scalar(value, n));
        }
    }
    Ok(out)
}

fn line_of(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())].matches('\n').count() + 1
}

/// The next element `<name attrs>` at or after `from`: (name, attributes, start of content,
/// end of the opening tag). Skips declarations and comments.
fn next_open(text: &str, mut from: usize) -> Option<(String, String, usize, usize)> {
    loop {
        let start = from + text.get(from..)?.find('<')?;
        let rest = &text[start..];
        if rest.starts_with("<?") {
            from = start + rest.find("?>")? + 2;
            continue;
        }
        if rest.starts_with("<!--") {
            from = start + rest.find("-->")? + 3;
            continue;
        }
        if rest.starts_with("</") {
            return None;
        }
        let end = start + rest.find('>')?;
        let inner = &text[start + 1..end];
        let (name, attrs) = inner.split_once(char::is_whitespace).unwrap_or((inner, ""));
        return Some((name.to_string(), attrs.to_string(), end + 1, start));
    }
}

fn parse_xml(text: &str) -> Result<BTreeMap<String, Node>, FileStorageError> {
    let root = text
        .find("<opencv_storage>")
        .ok_or_else(|| fail(1, "a FileStorage XML file has an <opencv_storage> element"))?;
    let mut pos = root + "<opencv_storage>".len();
    let mut out = BTreeMap::new();
    while let Some((name, attrs, content, start)) = next_open(text, pos) {
        let n = line_of(text, start);
        let close = format!("</{name}>");
        let end = content
            + text[content..]
                .find(&close)
                .ok_or_else(|| fail(n, format!("<{name}> has no {close}")))?;
        let body = &text[content..end];
        pos = end + close.len();
        if attrs.contains("opencv-matrix") {
            let mut fields = BTreeMap::new();
            for k in ["rows", "cols", "dt", "data"] {
                let (o, c) = (format!("<{k}>"), format!("</{k}>"));
                if let (Some(a), Some(b)) = (body.find(&o), body.find(&c)) {
                    let v = body.get(a + o.len()..b).unwrap_or("").trim().to_string();
                    fields.insert(k.to_string(), (v, line_of(text, content + a)));
                }
            }
            out.insert(name, matrix_from(&fields, n)?);
        } else if !body.contains('<') {
            let t = body.trim();
            let values: Vec<&str> = t.split_whitespace().collect();
            if values.len() > 1 && values.iter().all(|v| number(v, n).is_ok()) {
                let data: Vec<f64> = values.iter().filter_map(|v| number(v, n).ok()).collect();
                out.insert(
                    name,
                    Node::Matrix {
                        rows: 1,
                        cols: data.len(),
                        data,
                    },
                );
            } else {
                out.insert(name, scalar(t, n));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const YAML: &str = "%YAML:1.0\n---\nimage_width: 640\nname: \"rig # 2\"\nM1: !!opencv-matrix\n   rows: 2\n   cols: 2\n   dt: d\n   data: [ 1., 2.5e+00,\n       -3, 4. ]\nnested:\n   a: 1\nimageSize: [ 640, 480 ]\n";

    #[test]
    fn yaml_scalars_matrices_and_sequences_are_read() {
        let m = parse(YAML).unwrap();
        assert_eq!(m["image_width"], Node::Number(640.0));
        assert_eq!(m["name"], Node::Text("rig # 2".into()));
        assert_eq!(
            m["M1"],
            Node::Matrix {
                rows: 2,
                cols: 2,
                data: std::vec![1.0, 2.5, -3.0, 4.0]
            }
        );
        assert_eq!(
            m["imageSize"],
            Node::Matrix {
                rows: 1,
                cols: 2,
                data: std::vec![640.0, 480.0]
            }
        );
        assert!(!m.contains_key("a"));
    }

    #[test]
    fn xml_matches_yaml() {
        let xml = "<?xml version=\"1.0\"?>\n<opencv_storage>\n<image_width>640</image_width>\n<!-- c -->\n<M1 type_id=\"opencv-matrix\">\n  <rows>2</rows>\n  <cols>2</cols>\n  <dt>d</dt>\n  <data>\n    1. 2.5e+00\n -3 4.</data></M1>\n<imageSize>\n  640 480</imageSize>\n</opencv_storage>\n";
        let m = parse(xml).unwrap();
        let y = parse(YAML).unwrap();
        for k in ["image_width", "M1", "imageSize"] {
            assert_eq!(m[k], y[k], "{k}");
        }
    }

    #[test]
    fn malformed_matrices_name_the_line() {
        let bad = YAML.replace("-3, 4. ]", "-3 ]");
        let e = parse(&bad).unwrap_err();
        assert_eq!(e.line, 9, "{e}");
        assert!(e.message.contains("2 x 2"), "{e}");
        let e = parse("M1: 3\n").unwrap_err();
        assert!(e.message.contains("%YAML"), "{e}");
        let e = parse(&YAML.replace("rows: 2", "rows: two")).unwrap_err();
        assert_eq!(e.line, 6, "{e}");
        let e = parse("<opencv_storage><M1 type_id=\"opencv-matrix\"><rows>1</rows>").unwrap_err();
        assert!(e.message.contains("</M1>"), "{e}");
    }
}
