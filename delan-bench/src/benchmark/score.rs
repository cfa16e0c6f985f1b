//! From runs to the scorecard's cells: per (column, row) the geometric mean over seeds with
//! its paired-bootstrap 95 % interval, the ratio to the FF-NN, and ranks with ties.
use super::rows::geomean;
use super::tasks::ItemResult;
pub use crate::reproduce::stats::median;
use crate::reproduce::stats::{paired_bootstrap, Interval};
use serde::{Deserialize, Serialize};

/// One column of the ranked table: a task's test set (`panda 2x`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Column {
    pub task: String,
    pub set: String,
}

impl Column {
    pub fn label(&self) -> String {
        if self.set == "test" {
            self.task.clone()
        } else {
            format!("{} {}", self.task, self.set)
        }
    }
}

/// A row's result in one column.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Cell {
    pub row: String,
    /// Test nMSE per seed, seed order (NaN: that seed's run failed).
    #[serde(with = "super::num::many")]
    pub values: Vec<f64>,
    /// Geometric mean over seeds and its 95 % paired-bootstrap interval (`None` when a
    /// seed failed).
    pub error: Option<Interval>,
    /// Geometric mean over seeds of nMSE / FF-NN nMSE, paired by seed; < 1: better than
    /// the FF-NN.
    pub vs_ffnn: Option<Interval>,
    /// 1 + the number of rows that beat this one: row B beats A when the whole interval of
    /// B's paired ratio to A lies below 1. Overlapping rows share ranks. Failed rows rank
    /// after every other.
    pub rank: usize,
    pub failed: usize,
}

/// Every column of the items: each task's test sets in the order the runs scored them.
pub fn columns(items: &[ItemResult], tasks: &[String]) -> Vec<Column> {
    let mut out = Vec::new();
    for t in tasks {
        let sets = items
            .iter()
            .filter(|i| &i.task == t)
            .flat_map(|i| i.runs.iter())
            .find(|r| r.error.is_none())
            .map(|r| {
                let mut names: Vec<String> = r.scores.keys().cloned().collect();
                // Scales sort by value, not text ("10x" after "2x").
                names.sort_by(|a, b| scale_of(a).total_cmp(&scale_of(b)).then(a.cmp(b)));
                names
            })
            .unwrap_or_else(|| vec!["test".into()]);
        out.extend(sets.into_iter().map(|set| Column {
            task: t.clone(),
            set,
        }));
    }
    out
}

fn scale_of(set: &str) -> f64 {
    set.trim_end_matches('x').parse().unwrap_or(f64::INFINITY)
}

/// The values of `row` in `col`, per seed: `pick` of each run's score on the set.
pub fn per_seed(
    items: &[ItemResult],
    row: &str,
    col: &Column,
    seeds: usize,
    pick: impl Fn(&super::rows::Score) -> Option<f64>,
) -> Option<Vec<f64>> {
    let item = items.iter().find(|i| i.row == row && i.task == col.task)?;
    Some(
        (0..seeds as u64)
            .map(|s| {
                item.runs
                    .iter()
                    .find(|r| r.seed == s)
                    .and_then(|r| r.scores.get(&col.set))
                    .and_then(&pick)
                    .unwrap_or(f64::NAN)
            })
            .collect(),
    )
}

/// The geometric mean over `pick`ed seeds of `a_s / b_s`.
fn ratio(a: &[f64], b: &[f64], pick: &[usize]) -> f64 {
    let r: Vec<f64> = pick.iter().map(|&i| a[i] / b[i]).collect();
    geomean(&r)
}

/// The cells of one column for `rows` (rows the task skipped are absent).
pub fn cells(items: &[ItemResult], rows: &[String], col: &Column, seeds: usize) -> Vec<Cell> {
    let present: Vec<(String, Vec<f64>)> = rows
        .iter()
        .filter_map(|r| per_seed(items, r, col, seeds, |s| Some(s.error)).map(|v| (r.clone(), v)))
        .collect();
    let ok = |v: &[f64]| v.iter().all(|x| x.is_finite() && *x > 0.0);
    let ffnn = present.iter().find(|(r, _)| r == "ffnn").map(|(_, v)| v);
    let mut out: Vec<Cell> = present
        .iter()
        .map(|(row, v)| {
            let failed = v.iter().filter(|x| !(x.is_finite() && **x > 0.0)).count();
            let error = ok(v).then(|| {
                paired_bootstrap(seeds, |pick| {
                    geomean(&pick.iter().map(|&i| v[i]).collect::<Vec<_>>())
                })
            });
            let vs_ffnn = match ffnn {
                Some(f) if ok(v) && ok(f) && row != "ffnn" => {
                    Some(paired_bootstrap(seeds, |pick| ratio(v, f, pick)))
                }
                _ => None,
            };
            Cell {
                row: row.clone(),
                values: v.clone(),
                error,
                vs_ffnn,
                rank: 0,
                failed,
            }
        })
        .collect();
    let ranked: Vec<usize> = (0..out.len()).filter(|&i| out[i].failed == 0).collect();
    for &a in &ranked {
        let beaten_by = ranked
            .iter()
            .filter(|&&b| b != a)
            .filter(|&&b| {
                let (vb, va) = (&present[b].1, &present[a].1);
                paired_bootstrap(seeds, |pick| ratio(vb, va, pick)).high < 1.0
            })
            .count();
        out[a].rank = 1 + beaten_by;
    }
    let last = ranked.len() + 1;
    for c in out.iter_mut().filter(|c| c.failed > 0) {
        c.rank = last;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::benchmark::rows::{Score, SeedRun};
    use std::collections::BTreeMap;

    fn item(row: &str, values: &[f64]) -> ItemResult {
        ItemResult {
            row: row.into(),
            task: "t".into(),
            tuning: Vec::new(),
            lr: None,
            runs: values
                .iter()
                .enumerate()
                .map(|(s, &v)| SeedRun {
                    seed: s as u64,
                    train: Vec::new(),
                    lr: None,
                    validation_error: 0.0,
                    train_seconds: 0.0,
                    predict_us: None,
                    scores: BTreeMap::from([(
                        "test".to_string(),
                        Score {
                            error: v,
                            ..Score::default()
                        },
                    )]),
                    error: v.is_nan().then(|| "failed".into()),
                })
                .collect(),
        }
    }

    #[test]
    fn ranks_tie_where_the_paired_ratio_straddles_one() {
        // b is 10x a at every seed (a beats b for sure); c equals a up to seed noise on both
        // sides (a tie); d failed one seed.
        let items = vec![
            item("ffnn", &[1.0, 1.0, 1.0, 1.0]),
            item("a", &[0.1, 0.2, 0.15, 0.12]),
            item("b", &[1.0, 2.0, 1.5, 1.2]),
            item("c", &[0.12, 0.17, 0.16, 0.11]),
            item("d", &[0.01, f64::NAN, 0.01, 0.01]),
        ];
        let rows: Vec<String> = ["ffnn", "a", "b", "c", "d"].map(String::from).to_vec();
        let col = Column {
            task: "t".into(),
            set: "test".into(),
        };
        let cells = cells(&items, &rows, &col, 4);
        let rank = |r: &str| cells.iter().find(|c| c.row == r).unwrap().rank;
        assert_eq!((rank("a"), rank("c")), (1, 1), "a and c overlap: tied");
        // ffnn is beaten by a and c; b by a, c and ffnn (ffnn / b is 1 at seed 0 and
        // below 1 at the others, so the interval's top is below 1).
        assert_eq!(rank("ffnn"), 3);
        assert_eq!(rank("b"), 4);
        assert_eq!(rank("d"), 5, "a failed seed ranks last");
        let a = cells.iter().find(|c| c.row == "a").unwrap();
        let g = (0.1f64 * 0.2 * 0.15 * 0.12).powf(0.25);
        assert!((a.error.unwrap().estimate - g).abs() < 1e-12);
        assert!((a.vs_ffnn.unwrap().estimate - g).abs() < 1e-12);
        assert!(cells.iter().find(|c| c.row == "d").unwrap().error.is_none());
    }

    #[test]
    fn scale_columns_sort_by_value() {
        let mut i = item("a", &[1.0]);
        let s = i.runs[0].scores.remove("test").unwrap();
        for k in ["1x", "10x", "2x"] {
            i.runs[0].scores.insert(k.into(), s.clone());
        }
        let c = columns(&[i], &["t".into()]);
        let sets: Vec<&str> = c.iter().map(|c| c.set.as_str()).collect();
        assert_eq!(sets, ["1x", "2x", "10x"]);
    }
}
