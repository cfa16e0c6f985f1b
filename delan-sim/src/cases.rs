//! Dynamics cases `{q, v, a, tau_in}` as JSON: the layout of the reference files in
//! `tests/data/` and the input of `delan dynamics`, so a robot can be checked against another
//! tool (Pinocchio, RBDL, ...).
//!
//! A document is an object with a `cases` array, or a bare array of cases. Each case is an
//! object with the number arrays `q`, `v`, `a`, `tau_in`; other fields (a reference file's
//! expected outputs) are ignored. Errors name the case index and the field, and the element
//! index where a value is not a number.
use serde_json::Value;

/// One case: joint positions, velocities, accelerations and the torque for forward dynamics.
#[derive(Clone, Debug, PartialEq)]
pub struct Case {
    /// Joint positions.
    pub q: Vec<f64>,
    /// Joint velocities.
    pub v: Vec<f64>,
    /// Joint accelerations (input of inverse dynamics).
    pub a: Vec<f64>,
    /// Joint torques (input of forward dynamics).
    pub tau_in: Vec<f64>,
}

/// Why a case document was refused: where (case index, field, element) and what.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CaseError {
    /// Not JSON at all (serde_json's message carries line and column).
    #[error("not JSON: {0}")]
    Json(String),
    /// The document is neither `{"cases": [...]}` nor `[...]`.
    #[error("expected an object with a `cases` array or an array of cases, got {0}")]
    Layout(&'static str),
    /// A case or one of its fields is malformed.
    #[error("case {index}: {reason}")]
    Case {
        /// Position of the case in the document, from 0.
        index: usize,
        /// What is wrong, naming the field.
        reason: String,
    },
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// The fields of one case, in the order they are checked.
pub const FIELDS: [&str; 4] = ["q", "v", "a", "tau_in"];

fn case(index: usize, v: &Value) -> Result<Case, CaseError> {
    let bad = |reason: String| CaseError::Case { index, reason };
    let Value::Object(map) = v else {
        return Err(bad(format!(
            "expected an object {{q, v, a, tau_in}}, got {}",
            kind(v)
        )));
    };
    let mut out: [Vec<f64>; 4] = Default::default();
    for (slot, field) in out.iter_mut().zip(FIELDS) {
        let Some(x) = map.get(field) else {
            return Err(bad(format!("missing field `{field}`")));
        };
        let Value::Array(items) = x else {
            return Err(bad(format!(
                "`{field}` is {}, expected an array of numbers",
                kind(x)
            )));
        };
        *slot = items
            .iter()
            .enumerate()
            .map(|(j, item)| {
                item.as_f64().ok_or_else(|| {
                    bad(format!(
                        "`{field}`[{j}] is {}, expected a number",
                        kind(item)
                    ))
                })
            })
            .collect::<Result<_, _>>()?;
    }
    let [q, v, a, tau_in] = out;
    Ok(Case { q, v, a, tau_in })
}

/// Parses a case document (see the module doc). Lengths are not checked here: they depend
/// on the robot.
pub fn parse_cases(text: &str) -> Result<Vec<Case>, CaseError> {
    // serde_json refuses nesting deeper than 128 levels itself, so no input recurses far.
    let doc: Value = serde_json::from_str(text).map_err(|e| CaseError::Json(e.to_string()))?;
    let list = match &doc {
        Value::Array(items) => items,
        Value::Object(map) => match map.get("cases") {
            Some(Value::Array(items)) => items,
            Some(other) => {
                return Err(CaseError::Layout(match other {
                    Value::Object(_) => "`cases` as an object",
                    _ => "`cases` that is not an array",
                }))
            }
            None => return Err(CaseError::Layout("an object without `cases`")),
        },
        other => return Err(CaseError::Layout(kind(other))),
    };
    list.iter().enumerate().map(|(i, v)| case(i, v)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        parse_cases(text).unwrap_err().to_string()
    }

    #[test]
    fn both_layouts_parse_and_extra_fields_are_ignored() {
        let one = r#"{"q":[1,2],"v":[0,0],"a":[0.5,-1e-3],"tau_in":[3,4],"tau_rnea":[9,9]}"#;
        let want = Case {
            q: vec![1.0, 2.0],
            v: vec![0.0, 0.0],
            a: vec![0.5, -1e-3],
            tau_in: vec![3.0, 4.0],
        };
        assert_eq!(
            parse_cases(&format!("[{one}]")).unwrap(),
            vec![want.clone()]
        );
        let doc = format!(r#"{{"robot":"x","cases":[{one},{one}]}}"#);
        assert_eq!(parse_cases(&doc).unwrap(), vec![want.clone(), want]);
        assert_eq!(parse_cases("[]").unwrap(), vec![]);
    }

    #[test]
    fn errors_name_the_case_and_the_field() {
        let ok = r#"{"q":[1],"v":[1],"a":[1],"tau_in":[1]}"#;
        assert_eq!(
            err(&format!(r#"[{ok},{{"q":[1],"v":[1],"a":[1]}}]"#)),
            "case 1: missing field `tau_in`"
        );
        assert_eq!(
            err(&format!(
                r#"[{ok},{ok},{{"q":[1,"x"],"v":[1],"a":[1],"tau_in":[1]}}]"#
            )),
            "case 2: `q`[1] is a string, expected a number"
        );
        assert_eq!(
            err(r#"{"cases":[{"q":1,"v":[1],"a":[1],"tau_in":[1]}]}"#),
            "case 0: `q` is a number, expected an array of numbers"
        );
        assert_eq!(
            err("[7]"),
            "case 0: expected an object {q, v, a, tau_in}, got a number"
        );
        assert!(err(r#"{"q":[1]}"#).contains("without `cases`"));
        assert!(err(r#""text""#).contains("got a string"));
        assert!(err("[1,").starts_with("not JSON"));
        // Deep nesting is refused by serde_json's own limit, not by the stack.
        let deep = "[".repeat(100_000);
        assert!(err(&deep).starts_with("not JSON"));
    }
}
