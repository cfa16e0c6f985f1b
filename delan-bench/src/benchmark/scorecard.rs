//! SCORECARD.md, scorecard.json and scorecard.png from the items' results.
use super::profile::BenchProfile;
use super::rows::Row;
use super::score::{cells, columns, median, per_seed, Cell, Column};
use super::tasks::{ItemResult, Task};
use crate::reproduce::plot::{self, colors, Panel, Series};
use crate::reproduce::stats::{sig, Interval};
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Changes made to the benchmark after seeing a result, copied into SCORECARD.md.
pub const CHANGELOG: &str = include_str!("../../profiles/BENCH-CHANGELOG.md");

/// What the scorecard states about its run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Info {
    pub profile: BenchProfile,
    pub profile_origin: String,
    pub profile_sha256: String,
    pub commit: String,
    pub machine: String,
    pub jobs: usize,
    pub wall_seconds: f64,
    /// Sum of the items' wall times, s (across shards when merged).
    pub item_seconds: f64,
    pub shards: usize,
}

/// The commit the binary runs from: `git describe` of the working directory's checkout
/// (`-dirty` with uncommitted changes), else `unknown`.
pub fn commit() -> String {
    std::process::Command::new("git")
        .args(["describe", "--always", "--dirty", "--abbrev=12"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

/// The CPU model (from /proc/cpuinfo where there is one) and the logical CPUs.
pub fn machine() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, m)| m.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{model}, {cpus} logical CPUs")
}

#[derive(Serialize)]
struct Json<'a> {
    info: &'a Info,
    rows: &'a [Row],
    columns: Vec<(Column, Vec<Cell>)>,
    items: &'a [ItemResult],
}

fn interval(i: &Interval) -> String {
    format!("{} [{}, {}]", sig(i.estimate), sig(i.low), sig(i.high))
}

/// Writes the three files into `out`; returns SCORECARD.md's path.
pub fn write(
    out: &Path,
    info: &Info,
    rows: &[Row],
    tasks: &[Task],
    items: &[ItemResult],
) -> Result<PathBuf> {
    let p = &info.profile;
    let task_names: Vec<String> = tasks.iter().map(Task::name).collect();
    let cols = columns(items, &task_names);
    let names: Vec<String> = rows.iter().map(|r| r.name.clone()).collect();
    let table: Vec<(Column, Vec<Cell>)> = cols
        .iter()
        .map(|c| (c.clone(), cells(items, &names, c, p.seeds)))
        .collect();
    let mut md = String::new();
    let w = &mut md;
    writeln!(w, "# Benchmark scorecard: {}\n", p.name)?;
    writeln!(
        w,
        "- profile: `{}`, SHA-256 `{}`\n- commit: `{}`\n- machine: {}; {} parallel items, \
         each on one thread ({}); wall {:.0} s, items' sum {:.0} s{}\n- {} seeds per row \
         and task (paired: seed s is the same data draw and initialisation seed in every \
         row); tuning: learning rates {:?} x {} tuning seed(s) per network row and task, \
         on validation trajectories only\n",
        info.profile_origin,
        info.profile_sha256,
        info.commit,
        info.machine,
        info.jobs,
        if info.jobs > 1 {
            "timings contended"
        } else {
            "timings on an otherwise idle thread"
        },
        info.wall_seconds,
        info.item_seconds,
        if info.shards > 1 {
            format!(", merged from {} shards", info.shards)
        } else {
            String::new()
        },
        p.seeds,
        p.tune.lrs,
        p.tune.seeds,
    )?;
    writeln!(w, "## Rows\n")?;
    writeln!(w, "| row | what | role |\n|---|---|---|")?;
    for r in rows {
        let what = match &r.kind {
            super::rows::RowKind::Ffnn => format!(
                "FF-NN, {} hidden layers, the same width and depth as DeLaN",
                p.ffnn_activation
            ),
            super::rows::RowKind::Delan { prior, config } => format!(
                "DeLaN, prior `{prior}`{}, {} hidden layers, the robot's mass-matrix settings",
                config
                    .as_ref()
                    .map(|c| format!(" with `{c}`"))
                    .unwrap_or_default(),
                p.delan_activation
            ),
            super::rows::RowKind::Kind { kind } => format!(
                "model kind `{kind}`{}; fits its own hyperparameters, no learning rate",
                p.kinds
                    .get(kind)
                    .map(|c| format!(" with `{c}`"))
                    .unwrap_or_default()
            ),
        };
        let role = if r.reference {
            "reference"
        } else {
            "**under test**"
        };
        writeln!(w, "| {} | {what} | {role} |", r.name)?;
    }
    let (online, offline): (Vec<_>, Vec<_>) = table
        .iter()
        .cloned()
        .partition(|(c, _)| c.task.starts_with("online-"));
    writeln!(
        w,
        "\n## Torque nMSE on held-out data\n\nPer cell: geometric mean over the seeds of the \
         test nMSE (each joint's MSE over its torque variance, averaged over joints), its 95 % \
         paired-bootstrap interval, and (rank). Row B beats row A when the whole interval of \
         their per-seed ratio B/A lies below 1; a row's rank is 1 + the rows that beat it, so \
         rows that do not separate share a rank. `-`: the profile does not run the row on the \
         task. A failed seed ranks the row last.\n"
    )?;
    ranked(w, &names, &offline, p.seeds)?;
    if !online.is_empty() {
        writeln!(
            w,
            "\n## Online tracking on held-out trajectories\n\nThe lockstep 500 Hz loop, PD plus \
             the row's feed-forward learned while the training trajectories ran; per cell the \
             mean tracking error of the held-out executions (learning stopped), geometric mean \
             over seeds, interval and rank as above.\n"
        )?;
        ranked(w, &names, &online, p.seeds)?;
    }
    writeln!(
        w,
        "\n## Against the FF-NN\n\nGeometric mean over seeds of (row error / FF-NN error) on \
         the same seed, 95 % paired-bootstrap interval; below 1 is better than the FF-NN, \
         **bold** where the whole interval is on one side of 1.\n"
    )?;
    let others: Vec<String> = names.iter().filter(|n| *n != "ffnn").cloned().collect();
    header(w, &others)?;
    for (c, cs) in &table {
        let cells: Vec<String> = others
            .iter()
            .map(
                |n| match cs.iter().find(|x| &x.row == n).and_then(|x| x.vs_ffnn) {
                    None => "-".into(),
                    Some(i) if i.high < 1.0 || i.low > 1.0 => format!("**{}**", interval(&i)),
                    Some(i) => interval(&i),
                },
            )
            .collect();
        writeln!(w, "| {} | {} |", c.label(), cells.join(" | "))?;
    }
    physics(w, p, items, &names, &cols)?;
    cost(w, items, &names, &task_names)?;
    tuning(w, items, &names, &task_names)?;
    suite(w, p)?;
    let failures: Vec<String> = items
        .iter()
        .flat_map(|i| {
            i.runs.iter().filter_map(move |r| {
                r.error
                    .as_ref()
                    .map(|e| format!("- {} on {}, seed {}: {e}", i.row, i.task, r.seed))
            })
        })
        .collect();
    if !failures.is_empty() {
        writeln!(w, "\n## Failed runs\n\n{}", failures.join("\n"))?;
    }
    // One level down, so the change log's title sits under the scorecard's.
    writeln!(w, "\n#{}", CHANGELOG.trim_end())?;
    let path = out.join("SCORECARD.md");
    crate::reproduce::write_atomic(&path, md.as_bytes())?;
    crate::reproduce::write_json(
        &out.join("scorecard.json"),
        &Json {
            info,
            rows,
            columns: table.clone(),
            items,
        },
    )?;
    figure(&out.join("scorecard.png"), p, rows, &offline)?;
    Ok(path)
}

/// One ranked table: a line per column, a cell per row.
fn ranked(
    w: &mut String,
    names: &[String],
    table: &[(Column, Vec<Cell>)],
    seeds: usize,
) -> Result<()> {
    header(w, names)?;
    for (c, cs) in table {
        let cells: Vec<String> = names
            .iter()
            .map(|n| match cs.iter().find(|x| &x.row == n) {
                None => "-".into(),
                Some(x) => match &x.error {
                    Some(i) => format!("{} ({})", interval(i), x.rank),
                    None => format!("failed {}/{seeds} ({})", x.failed, x.rank),
                },
            })
            .collect();
        writeln!(w, "| {} | {} |", c.label(), cells.join(" | "))?;
    }
    Ok(())
}

/// A trajectory list as written, or its count and range when long (generated ones).
fn names(v: &[String]) -> String {
    match v {
        [a, .., b] if v.len() > 4 => format!("{} trajectories ({a} to {b})", v.len()),
        _ => v.join(", "),
    }
}

fn header(w: &mut String, names: &[String]) -> Result<()> {
    writeln!(w, "| task | {} |", names.join(" | "))?;
    writeln!(w, "|---|{}", "---|".repeat(names.len()))?;
    Ok(())
}

/// Per component, H, dissipation and energy: medians over seeds of each score.
fn physics(
    w: &mut String,
    p: &BenchProfile,
    items: &[ItemResult],
    names: &[String],
    cols: &[Column],
) -> Result<()> {
    writeln!(
        w,
        "\n## Physical consistency and components\n\nMedians over seeds, on each task's \
         training-scale test set. Components: the inertial / Coriolis / gravity torques' \
         MSE against the plant's rigid body over each joint's total-torque variance (DeLaN \
         rows). H > 0: the share of \
         test samples whose learned mass matrix is positive definite (`constr.`: by \
         construction). Dissipative: the share with qd . tau_friction >= 0 (rows with a \
         friction part). Energy: passive-rollout drift |E(x_K) - E(x_0)| / max T_true of the \
         plant's energy at the learned rollout's end (frictionless plants only; inf: \
         diverged).\n"
    )?;
    writeln!(
        w,
        "| task | row | inertial | Coriolis | gravity | H > 0 | dissipative | energy |\n|---|---|---|---|---|---|---|---|"
    )?;
    for c in cols.iter().filter(|c| c.set == "test" || c.set == "1x") {
        for n in names {
            let get = |f: &dyn Fn(&super::rows::Score) -> Option<f64>| {
                per_seed(items, n, c, p.seeds, f).map(|v| median(&v))
            };
            let Some(_) = get(&|s| Some(s.error)) else {
                continue;
            };
            let comp = |k: usize| fmt(get(&|s| s.components.as_ref().map(|c| c[k])));
            let constr = per_seed(items, n, c, p.seeds, |s| {
                Some(if s.h_by_construction { 1.0 } else { 0.0 })
            })
            .is_some_and(|v| v.contains(&1.0));
            let h = if constr {
                "constr.".to_string()
            } else {
                fmt(get(&|s| s.h_positive))
            };
            let cells = [
                comp(0),
                comp(1),
                comp(2),
                h,
                fmt(get(&|s| s.dissipative)),
                fmt(get(&|s| s.energy_drift)),
            ];
            // A row with nothing physical to score (the FF-NN, GPR) has no line.
            if cells.iter().all(|c| c == "-") {
                continue;
            }
            writeln!(w, "| {} | {n} | {} |", c.task, cells.join(" | "))?;
        }
    }
    Ok(())
}

fn fmt(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_nan() => "-".into(),
        Some(x) => sig(x),
        None => "-".into(),
    }
}

fn cost(w: &mut String, items: &[ItemResult], names: &[String], tasks: &[String]) -> Result<()> {
    writeln!(
        w,
        "\n## Cost\n\nMedian over seeds: training seconds per run (online: the whole run) / \
         the real-time predictor's µs per sample (f64, one sample at a time; `-`: the row has \
         no real-time path, or the task measures none).\n"
    )?;
    by_task(w, items, names, tasks, |i| {
        let secs: Vec<f64> = i.runs.iter().map(|r| r.train_seconds).collect();
        let us: Vec<f64> = i
            .runs
            .iter()
            .map(|r| r.predict_us.unwrap_or(f64::NAN))
            .collect();
        format!(
            "{} s / {} µs",
            fmt(Some(median(&secs))),
            fmt(Some(median(&us)))
        )
    })
}

fn tuning(w: &mut String, items: &[ItemResult], names: &[String], tasks: &[String]) -> Result<()> {
    writeln!(
        w,
        "\n## Tuning\n\nThe learning rate each network row runs at, chosen on the task's \
         validation trajectories (lowest geometric-mean validation error over the tuning \
         seeds: nMSE offline, tracking error online); `edge`: the choice is at the end of \
         the grid, so a better rate may lie beyond it.\n"
    )?;
    by_task(w, items, names, tasks, |i| match i.lr {
        None if i.tuning.is_empty() => "own fit".into(),
        None => "every rate failed".into(),
        Some(lr) => {
            let edge = i.tuning.first().is_some_and(|p| p.lr == lr)
                || i.tuning.last().is_some_and(|p| p.lr == lr);
            format!("{}{}", sig(lr), if edge { " (edge)" } else { "" })
        }
    })
}

/// A table with a line per task and a cell per row: `cell` of the row's item, `-` where the
/// profile does not run the row on the task.
fn by_task(
    w: &mut String,
    items: &[ItemResult],
    names: &[String],
    tasks: &[String],
    cell: impl Fn(&ItemResult) -> String,
) -> Result<()> {
    header(w, names)?;
    for t in tasks {
        let cells: Vec<String> = names
            .iter()
            .map(|n| {
                items
                    .iter()
                    .find(|i| &i.row == n && &i.task == t)
                    .map_or_else(|| "-".into(), &cell)
            })
            .collect();
        writeln!(w, "| {t} | {} |", cells.join(" | "))?;
    }
    Ok(())
}

fn suite(w: &mut String, p: &BenchProfile) -> Result<()> {
    let c = &p.characters;
    writeln!(
        w,
        "\n## The suite\n\n- **characters-n**: the shipped 2-dof character data; n training \
         characters drawn per seed from those neither validation ({}) nor test ({}); {} \
         steps, {}x{} networks.",
        c.validation.join(", "),
        c.test.join(", "),
        c.steps,
        c.width,
        c.depth
    )?;
    for (name, t) in &p.cosines {
        writeln!(
            w,
            "- **{name}**: `{}` cosines on plant `{}`{}; torques from the plant's inverse \
             dynamics along the exact trajectories, sampled every {} s for {} s (data seed \
             {}); train {}, validation {}, test {} at scales {:?} (extrapolation above 1); \
             {} steps, {}x{} networks.",
            t.robot,
            t.plant,
            t.noise
                .as_ref()
                .map(|n| format!(
                    ", sensor noise q {} rad, qd {} rad/s, qdd {} rad/s^2",
                    n.q_std, n.qd_std, n.qdd_std
                ))
                .unwrap_or_default(),
            t.dt,
            t.duration,
            t.data_seed,
            names(&t.train),
            names(&t.validation),
            names(&t.test),
            t.scales,
            t.steps,
            t.width,
            t.depth
        )?;
    }
    for (name, t) in &p.online {
        writeln!(
            w,
            "- **online-{name}**: `{}` ({} plant), lockstep 500 Hz loop with the robot's PD \
             gains; the row learns while {} run{} {} time(s), {} gradient steps after each; \
             scored on {} with learning stopped, the rate chosen on {}; {}x{} networks.",
            t.robot,
            t.plant,
            t.train.join(", "),
            if t.train.len() == 1 { "s" } else { "" },
            t.iterations,
            t.steps_per_trajectory,
            t.test.join(", "),
            t.validation.join(", "),
            t.width,
            t.depth
        )?;
    }
    writeln!(
        w,
        "- every network row: batch {}, loss `{}`, early stopping on the validation \
         trajectories ({} evaluations per run, patience {} of them, best weights \
         restored).",
        p.batch,
        p.loss,
        super::rows::EVALUATIONS,
        p.patience
    )?;
    Ok(())
}

/// One panel: per column, each row's geometric mean and interval.
fn figure(
    path: &Path,
    p: &BenchProfile,
    rows: &[Row],
    table: &[(Column, Vec<Cell>)],
) -> Result<()> {
    let names: Vec<&String> = rows.iter().map(|r| &r.name).collect();
    let categories: Vec<String> = table.iter().map(|(c, _)| c.label()).collect();
    let k = names.len().max(1) as f64;
    let series = names
        .iter()
        .enumerate()
        .map(|(j, &n)| {
            // The reproduction's colours: a DeLaN row is `delan-<prior>` there.
            let colour = match &rows[j].kind {
                super::rows::RowKind::Delan { prior, .. } => {
                    colors::model(&format!("delan-{prior}"))
                }
                _ => colors::model(n),
            };
            // Rows side by side within a column.
            let dx = (j as f64 - (k - 1.0) / 2.0) * 0.6 / k;
            let pts: Vec<(f64, f64, f64, f64)> = table
                .iter()
                .enumerate()
                .filter_map(|(x, (_, cs))| {
                    let i = cs.iter().find(|c| &c.row == n)?.error?;
                    Some((x as f64 + dx, i.estimate, i.low, i.high))
                })
                .collect();
            Series::line(
                plot::model_label(n).to_string(),
                colour,
                pts.iter().map(|q| (q.0, q.1)).collect(),
            )
            .unjoined()
            .with_band(pts.iter().map(|q| (q.0, q.2, q.3)).collect())
        })
        .collect();
    let panel = Panel {
        title: format!(
            "test torque nMSE, geometric mean over {} seeds, 95 % intervals",
            p.seeds
        ),
        x_label: "task".into(),
        y_label: "nMSE".into(),
        log_y: true,
        series,
        categories,
        ..Panel::default()
    };
    let width = (160 * table.len()).max(900) as u32;
    plot::line_figure(path, "delan benchmark", &[panel], 1, (width, 520))
}
