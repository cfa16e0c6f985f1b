//! The task suite and one (row, task) item: tune the row's learning rate on the task's
//! validation trajectories, then train and score it at every seed.
use super::data::{character_fit, character_test, CosinePlant, FitData, TestData};
pub use super::item::{Env, ItemResult};
use super::profile::BenchProfile;
use super::rows::{choose_lr, fit_row, request, score, tune_grid, Budget, Row, SeedRun, TunePoint};
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// One task of the suite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "type")]
pub enum Task {
    /// 2-dof characters, trained on `size` of them.
    Characters { size: usize },
    /// The profile's `[cosines.<name>]` task.
    Cosine { name: String },
    /// The profile's `[online.<name>]` task.
    Online { name: String },
}

impl Task {
    /// Every task of the profile, in scorecard order.
    pub fn all(p: &BenchProfile) -> Vec<Task> {
        p.characters
            .sizes
            .iter()
            .map(|&size| Task::Characters { size })
            .chain(
                p.cosines
                    .keys()
                    .map(|name| Task::Cosine { name: name.clone() }),
            )
            .chain(
                p.online
                    .keys()
                    .map(|name| Task::Online { name: name.clone() }),
            )
            .collect()
    }

    /// `characters-3`, `panda`.
    pub fn name(&self) -> String {
        match self {
            Task::Characters { size } => format!("characters-{size}"),
            Task::Cosine { name } => name.clone(),
            Task::Online { name } => format!("online-{name}"),
        }
    }

    /// Rows the profile does not run on this task.
    pub fn skips(&self, p: &BenchProfile, row: &str) -> bool {
        let skip = match self {
            Task::Characters { .. } => &p.characters.skip,
            Task::Cosine { name } => &p.cosines[name].skip,
            Task::Online { name } => &p.online[name].skip,
        };
        skip.iter().any(|s| s == row)
    }
}

/// Tunes `row` on `task`'s validation data and runs its seeds.
pub fn run_item(env: &Env, row: &Row, task: &Task) -> Result<ItemResult> {
    let p = env.profile;
    match task {
        Task::Characters { size } => {
            let c = &p.characters;
            let data = env
                .characters
                .context("the character dataset is not loaded")?;
            let budget = Budget {
                robot: env.catalog.robot("two-link")?,
                kinds: None,
                steps: c.steps,
                width: c.width,
                depth: c.depth,
            };
            let test = character_test(data, c)?;
            run(
                env,
                row,
                task,
                &budget,
                &|seed| character_fit(data, c, *size, seed),
                &test,
                None,
            )
        }
        Task::Cosine { name } => {
            let t = &p.cosines[name];
            let plant = CosinePlant::new(env.catalog, t)?;
            let fit = plant.fit(t)?;
            let test = plant.test(t)?;
            let budget = Budget {
                robot: plant.robot,
                kinds: Some(&t.kinds),
                steps: t.steps,
                width: t.width,
                depth: t.depth,
            };
            // Energy is conserved by the true passive motion only without friction.
            let rollouts =
                plant
                    .friction
                    .is_none()
                    .then_some((&plant.model, t.dt, t.rollout_steps));
            run(
                env,
                row,
                task,
                &budget,
                &|_| Ok(fit.clone()),
                &test,
                rollouts,
            )
        }
        Task::Online { name } => super::online::run_item(env, row, name, &p.online[name]),
    }
}

type FitFor<'a> = dyn Fn(u64) -> Result<FitData> + 'a;

fn run(
    env: &Env,
    row: &Row,
    task: &Task,
    budget: &Budget,
    fit_for: &FitFor,
    test: &TestData,
    rollouts: Option<(&delan_sim::Model, f64, usize)>,
) -> Result<ItemResult> {
    let p = env.profile;
    // Tuning sees `fit_for` only: the test sets are not in its reach.
    let tuning = if row.tunes_lr() {
        tune(env, row, budget, fit_for)
    } else {
        Vec::new()
    };
    let lr = row.tunes_lr().then(|| choose_lr(&tuning)).transpose();
    let mut runs = Vec::new();
    for seed in 0..p.seeds as u64 {
        let fit = fit_for(seed)?;
        let mut run = SeedRun::new(
            seed,
            fit.train_labels(),
            lr.as_ref().ok().copied().flatten(),
        );
        let outcome = (|| -> Result<()> {
            let lr = match &lr {
                Ok(l) => *l,
                Err(e) => anyhow::bail!("tuning: {e:#}"),
            };
            let req = request(
                p,
                env.catalog,
                row,
                budget,
                &fit,
                lr.unwrap_or(delan_core::request::TrainRequest::default().lr),
                seed,
            )?;
            let f = fit_row(env.catalog, &req, &fit)?;
            run.validation_error = f.validation_error;
            run.train_seconds = f.train_seconds;
            run.predict_us = f.predict_us;
            for set in &test.sets {
                let (plant, dt, steps) =
                    rollouts.map_or((None, 0.0, 0), |(m, d, s)| (Some(m), d, s));
                let physical = matches!(row.kind, super::rows::RowKind::Delan { .. });
                let s = score(&f.model, physical, set, plant, dt, steps)
                    .with_context(|| format!("scoring on {}", set.name))?;
                run.scores.insert(set.name.clone(), s);
            }
            Ok(())
        })();
        if let Err(e) = outcome {
            run.scores.clear();
            run.error = Some(format!("{e:#}"));
        }
        runs.push(run);
    }
    Ok(ItemResult {
        row: row.name.clone(),
        task: task.name(),
        tuning,
        lr: lr.ok().flatten(),
        runs,
    })
}

/// Every rate of the grid at every tuning seed, scored on the validation trajectories.
fn tune(env: &Env, row: &Row, budget: &Budget, fit_for: &FitFor) -> Vec<TunePoint> {
    tune_grid(env.profile, |lr, seed| {
        let fit = fit_for(seed)?;
        let req = request(env.profile, env.catalog, row, budget, &fit, lr, seed)?;
        Ok(fit_row(env.catalog, &req, &fit)?.validation_error)
    })
}
