//! Numeric CSV logs: one sample per line, the fields of a trajectory in column ranges
//! (`q=0:7,qd=7:14,tau=14:21`).
//!
//! Written here rather than taken from the `csv` crate because robot logs are plain numbers
//! and often space-aligned, which needs whitespace runs as one delimiter; every error names
//! the file, the line and the column.
use crate::dataset::estimate::RawTrajectory;
use crate::error::{Error, Result};
use std::ops::Range;
use std::path::Path;

/// A field of a trajectory and the half-open column range it occupies.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ColumnMap {
    pub q: Range<usize>,
    pub qd: Option<Range<usize>>,
    pub qdd: Option<Range<usize>>,
    pub tau: Range<usize>,
    pub t: Option<usize>,
}

impl ColumnMap {
    /// Joints per sample (the width of q).
    pub fn n_dof(&self) -> usize {
        self.q.len()
    }

    /// One past the last column read.
    pub fn width(&self) -> usize {
        [
            Some(self.q.end),
            self.qd.as_ref().map(|r| r.end),
            self.qdd.as_ref().map(|r| r.end),
            Some(self.tau.end),
            self.t.map(|c| c + 1),
        ]
        .into_iter()
        .flatten()
        .max()
        .unwrap_or(0)
    }
}

impl std::str::FromStr for ColumnMap {
    type Err = Error;
    /// Parses `q=A:B,qd=C:D,tau=E:F[,qdd=G:H][,t=I]`: half-open, zero-based column ranges of
    /// equal width for q, qd, qdd and tau, and one column for t (`I` or `I:I+1`).
    fn from_str(s: &str) -> Result<Self> {
        let bad = |m: String| Error::Config(format!("--columns '{s}': {m}"));
        let mut fields: std::collections::BTreeMap<&str, Range<usize>> = Default::default();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (name, range) = part
                .split_once('=')
                .ok_or_else(|| bad(format!("'{part}' is not field=start:end")))?;
            let name = name.trim();
            if !["q", "qd", "qdd", "tau", "t"].contains(&name) {
                return Err(bad(format!("unknown field '{name}' (q, qd, qdd, tau, t)")));
            }
            let num = |x: &str| {
                x.trim()
                    .parse::<usize>()
                    .map_err(|_| bad(format!("'{x}' in '{part}' is not a column index")))
            };
            let r = match range.split_once(':') {
                Some((a, b)) => num(a)?..num(b)?,
                None => {
                    let a = num(range)?;
                    a..a + 1
                }
            };
            if r.start >= r.end {
                return Err(bad(format!("'{part}' is an empty range")));
            }
            if fields.insert(name, r).is_some() {
                return Err(bad(format!("'{name}' given twice")));
            }
        }
        let need = |f: &str| {
            fields
                .get(f)
                .cloned()
                .ok_or_else(|| bad(format!("'{f}' is required")))
        };
        let map = ColumnMap {
            q: need("q")?,
            tau: need("tau")?,
            qd: fields.get("qd").cloned(),
            qdd: fields.get("qdd").cloned(),
            t: match fields.get("t") {
                None => None,
                Some(r) if r.len() == 1 => Some(r.start),
                Some(r) => {
                    return Err(bad(format!(
                        "t takes one column, got {}:{}",
                        r.start, r.end
                    )))
                }
            },
        };
        let n = map.n_dof();
        for (name, r) in [
            ("tau", Some(&map.tau)),
            ("qd", map.qd.as_ref()),
            ("qdd", map.qdd.as_ref()),
        ] {
            if let Some(r) = r {
                if r.len() != n {
                    return Err(bad(format!("'{name}' has {} columns, q has {n}", r.len())));
                }
            }
        }
        let ranges: Vec<(&str, &Range<usize>)> = fields.iter().map(|(k, v)| (*k, v)).collect();
        for (i, (a, ra)) in ranges.iter().enumerate() {
            for (b, rb) in &ranges[i + 1..] {
                if ra.start < rb.end && rb.start < ra.end {
                    return Err(bad(format!("'{a}' and '{b}' share columns")));
                }
            }
        }
        Ok(map)
    }
}

/// The column separator of a CSV log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Delimiter {
    /// The first data line decides: comma if it has one, else tab, else whitespace.
    Auto,
    Comma,
    Tab,
    /// Any run of spaces or tabs.
    Whitespace,
}

impl std::str::FromStr for Delimiter {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(Delimiter::Auto),
            "," | "comma" => Ok(Delimiter::Comma),
            "tab" | "\t" => Ok(Delimiter::Tab),
            "space" | " " | "whitespace" => Ok(Delimiter::Whitespace),
            other => Err(Error::Config(format!(
                "delimiter '{other}' (auto, ',', space, tab)"
            ))),
        }
    }
}

/// How to read a CSV log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CsvOptions {
    pub columns: ColumnMap,
    /// The first non-comment line holds column names.
    pub header: bool,
    pub delimiter: Delimiter,
}

fn split(line: &str, d: Delimiter) -> Vec<&str> {
    match d {
        Delimiter::Comma => line.split(',').map(str::trim).collect(),
        Delimiter::Tab => line.split('\t').map(str::trim).collect(),
        Delimiter::Whitespace | Delimiter::Auto => line.split_whitespace().collect(),
    }
}

/// Reads one CSV log as a trajectory labelled `label`. Blank lines and lines starting with
/// `#` are skipped; every data line must have the same number of columns, at least as many
/// as the map reads, and every value read must be a finite number.
pub fn read_csv(path: &Path, label: &str, opts: &CsvOptions) -> Result<RawTrajectory> {
    let bytes = crate::bounds::read_file(path, crate::bounds::MAX_LOG_BYTES)?;
    let text = String::from_utf8(bytes).map_err(|e| Error::Dataset {
        path: path.to_path_buf(),
        reason: format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
    })?;
    parse_csv(&text, path, label, opts)
}

/// [`read_csv`] of text already in memory; `path` names it in errors.
pub fn parse_csv(text: &str, path: &Path, label: &str, opts: &CsvOptions) -> Result<RawTrajectory> {
    let bad = |line: usize, reason: String| Error::Dataset {
        path: path.to_path_buf(),
        reason: format!("line {line}: {reason}"),
    };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let map = &opts.columns;
    let n = map.n_dof();
    let width = map.width();
    let mut delim = opts.delimiter;
    let mut columns = None;
    let mut header_pending = opts.header;
    let mut t = map.t.map(|_| Vec::new());
    let (mut q, mut tau) = (Vec::new(), Vec::new());
    let mut qd = map.qd.as_ref().map(|_| Vec::new());
    let mut qdd = map.qdd.as_ref().map(|_| Vec::new());
    // Lines end in \n, \r\n or a lone \r (old Mac and some loggers' files; `str::lines`
    // alone reads such a file as one line).
    for (i, raw_line) in text
        .split('\n')
        .flat_map(|l| l.strip_suffix('\r').unwrap_or(l).split('\r'))
        .enumerate()
    {
        let line_no = i + 1;
        let line = raw_line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if delim == Delimiter::Auto {
            delim = if line.contains(',') {
                Delimiter::Comma
            } else if line.contains('\t') {
                Delimiter::Tab
            } else {
                Delimiter::Whitespace
            };
        }
        let cells = split(line, delim);
        if header_pending {
            header_pending = false;
            if cells.len() < width {
                return Err(bad(
                    line_no,
                    format!(
                        "the header names {} columns, --columns reads up to column {}",
                        cells.len(),
                        width - 1
                    ),
                ));
            }
            columns = Some(cells.len());
            continue;
        }
        match columns {
            None => {
                if cells.len() < width {
                    return Err(bad(
                        line_no,
                        format!(
                            "{} columns, but --columns reads up to column {}",
                            cells.len(),
                            width - 1
                        ),
                    ));
                }
                columns = Some(cells.len());
            }
            Some(c) if c != cells.len() => {
                return Err(bad(
                    line_no,
                    format!("{} columns, the lines before have {c}", cells.len()),
                ))
            }
            _ => {}
        }
        let first_row = q.is_empty();
        let value = |c: usize| -> Result<f64> {
            let cell = cells[c];
            match cell.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                Ok(v) => Err(bad(line_no, format!("column {c}: non-finite value {v}"))),
                Err(_) => Err(bad(
                    line_no,
                    format!(
                        "column {c}: '{}' is not a number{}",
                        cell.chars().take(40).collect::<String>(),
                        if first_row && !opts.header {
                            " (a header line? pass --header)"
                        } else {
                            ""
                        }
                    ),
                )),
            }
        };
        let push = |dst: &mut Vec<f64>, r: &Range<usize>| -> Result<()> {
            for c in r.clone() {
                dst.push(value(c)?);
            }
            Ok(())
        };
        // The dataset value bound, counted as the rows come (a log's size alone does not
        // bound them: "0\n" is two bytes a value).
        let held = q.len()
            + tau.len()
            + qd.as_ref().map_or(0, Vec::len)
            + qdd.as_ref().map_or(0, Vec::len);
        if held + width > crate::dataset::npz::MAX_NPZ_VALUES {
            return Err(bad(
                line_no,
                format!(
                    "more than {} values, the most a dataset may hold (delan bounds)",
                    crate::dataset::npz::MAX_NPZ_VALUES
                ),
            ));
        }
        push(&mut q, &map.q)?;
        push(&mut tau, &map.tau)?;
        if let (Some(v), Some(r)) = (qd.as_mut(), map.qd.as_ref()) {
            push(v, r)?;
        }
        if let (Some(v), Some(r)) = (qdd.as_mut(), map.qdd.as_ref()) {
            push(v, r)?;
        }
        if let (Some(v), Some(c)) = (t.as_mut(), map.t) {
            v.push(value(c)?);
        }
    }
    if q.is_empty() {
        return Err(Error::Dataset {
            path: path.to_path_buf(),
            reason: "no data lines".into(),
        });
    }
    Ok(RawTrajectory {
        label: label.to_string(),
        n_dof: n,
        t,
        q,
        qd,
        qdd,
        tau,
        truth: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(cols: &str, header: bool) -> CsvOptions {
        CsvOptions {
            columns: cols.parse().unwrap(),
            header,
            delimiter: Delimiter::Auto,
        }
    }

    #[test]
    fn column_maps_parse_and_bad_ones_are_named() {
        let m: ColumnMap = "q=0:2,qd=2:4,tau=4:6,t=6".parse().unwrap();
        assert_eq!(
            (m.q, m.qd, m.tau, m.t, m.qdd),
            (0..2, Some(2..4), 4..6, Some(6), None)
        );
        for (spec, needle) in [
            ("q=0:2,tau=2:5", "'tau' has 3 columns"),
            ("q=0:2", "'tau' is required"),
            ("q=0:2,tau=1:3", "share columns"),
            ("q=0:2,tau=2:4,x=5", "unknown field 'x'"),
            ("q=0:2,tau=2:4,q=6:8", "given twice"),
            ("q=2:2,tau=2:4", "empty range"),
            ("q=0:a,tau=2:4", "'a'"),
            ("q=0:2,tau=2:4,t=4:6", "one column"),
        ] {
            let e = spec.parse::<ColumnMap>().unwrap_err().to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
    }

    #[test]
    fn delimiters_headers_and_comments() {
        let p = Path::new("log.csv");
        let comma = "# robot log\nt,q0,q1,tau0,tau1\n0,1,2,3,4\n\n0.1, 5 ,6,7,8\r\n";
        let r = parse_csv(comma, p, "a", &opts("t=0,q=1:3,tau=3:5", true)).unwrap();
        assert_eq!(r.q, vec![1.0, 2.0, 5.0, 6.0]);
        assert_eq!(r.tau, vec![3.0, 4.0, 7.0, 8.0]);
        assert_eq!(r.t, Some(vec![0.0, 0.1]));
        assert!(r.qd.is_none() && r.qdd.is_none());
        let spaced = "  1   2 3 4\n5\t6   7 8\n";
        let r = parse_csv(spaced, p, "a", &opts("q=0:2,tau=2:4", false)).unwrap();
        assert_eq!(r.q, vec![1.0, 2.0, 5.0, 6.0]);
        let tabs = "1\t2\t3\t4\n5\t6\t7\t8\n";
        let r = parse_csv(tabs, p, "a", &opts("q=0:2,tau=2:4", false)).unwrap();
        assert_eq!(r.tau, vec![3.0, 4.0, 7.0, 8.0]);
        // CR-only line endings, with a header and a comment, read like LF ones.
        let cr = "# log\rq0,q1,tau0,tau1\r1,2,3,4\r5,6,7,8\r";
        let r = parse_csv(cr, p, "a", &opts("q=0:2,tau=2:4", true)).unwrap();
        assert_eq!(r.q, vec![1.0, 2.0, 5.0, 6.0]);
        assert_eq!(r.tau, vec![3.0, 4.0, 7.0, 8.0]);
    }

    #[test]
    fn bad_lines_are_named() {
        let p = Path::new("log.csv");
        let o = opts("q=0:2,tau=2:4", false);
        for (text, needle) in [
            (
                "q0,q1,t0,t1\n1,2,3,4\n",
                "line 1: column 0: 'q0' is not a number (a header line? pass --header)",
            ),
            (
                "1,2,3,4\n1,2,3\n",
                "line 2: 3 columns, the lines before have 4",
            ),
            (
                "1,2,3\n",
                "line 1: 3 columns, but --columns reads up to column 3",
            ),
            (
                "1,2,3,4\n1,2,nan,4\n",
                "line 2: column 2: non-finite value NaN",
            ),
            ("1,2,3,4\n1,,3,4\n", "line 2: column 1: '' is not a number"),
            ("# nothing\n\n", "no data lines"),
        ] {
            let e = parse_csv(text, p, "a", &o).unwrap_err().to_string();
            assert!(e.contains("log.csv") && e.contains(needle), "{text:?}: {e}");
        }
    }
}
