//! The online tasks: each row learns in the lockstep 500 Hz loop (PD + its feed-forward)
//! while the robot executes the training trajectories, then executes held-out ones with
//! learning stopped (thesis 4.1). The score is the tracking error of the held-out
//! executions; the learning rate is chosen on validation trajectories, run the same way.
use super::item::{Env, ItemResult};
use super::profile::{BenchProfile, OnlineTask};
use super::rows::{choose_lr, tune_grid, Row, RowKind, Score, SeedRun};
use anyhow::{Context, Result};
use delan_control::{
    run_online_with, Clock, Hooks, LearnerConfig, LearnerNetwork, ModelKind, OnlineConfig,
};

/// The online run of `row` on `task` with learning rate `lr` and seed `seed`, executing
/// `test` after training.
fn config(
    env: &Env,
    row: &Row,
    task: &OnlineTask,
    test: &[String],
    lr: f64,
    seed: u64,
) -> Result<OnlineConfig> {
    let p: &BenchProfile = env.profile;
    let robot = env.catalog.robot(&task.robot)?;
    let base = robot.learner.clone();
    let (model, activation) = match &row.kind {
        RowKind::Ffnn => (ModelKind::Ffnn, p.ffnn_activation()?),
        RowKind::Delan { .. } => (ModelKind::Delan, p.delan_activation()?),
        RowKind::Kind { kind } => (ModelKind::Baseline(kind.clone()), p.delan_activation()?),
    };
    let prior = match &row.kind {
        RowKind::Delan { prior, config } => {
            robot.prior(&env.catalog.registry, prior, config.as_ref())?
        }
        _ => base.prior.clone(),
    };
    let baseline = match &row.kind {
        RowKind::Kind { kind } => {
            let mut c = p.kinds.get(kind).cloned().unwrap_or(serde_json::json!({}));
            if let Some(over) = task.kinds.get(kind) {
                delan_core::prior::registry::merge(&mut c, over);
            }
            c
        }
        _ => base.baseline.clone(),
    };
    let mut training = base.training;
    training.lr = lr;
    training.loss = p.loss;
    let learner = LearnerConfig {
        network: LearnerNetwork {
            width: task.width,
            depth: task.depth,
            activation,
            ..base.network
        },
        training,
        steps_per_trajectory: Some(task.steps_per_trajectory),
        prior,
        baseline,
        ..base
    };
    let plant = super::profile::plant_preset(robot, &task.plant)?;
    Ok(OnlineConfig {
        robot: task.robot.clone(),
        trajectories: task.trajectories,
        train: task.train.clone(),
        test: test.to_vec(),
        model,
        iterations: task.iterations,
        seed,
        clock: Clock::Lockstep,
        learner,
        data: env.data_path.to_path_buf(),
        plant,
        ..OnlineConfig::default()
    })
}

/// Mean tracking error over the executions of `test` (learning stopped).
fn tracking(env: &Env, cfg: &OnlineConfig) -> Result<f64> {
    let report = run_online_with(cfg, env.catalog, Hooks::default())
        .with_context(|| format!("online run ({} on {})", cfg.model.name(), cfg.robot))?;
    if let Some(f) = report.trainer_failures.first() {
        anyhow::bail!(
            "{} of the trainer's epochs failed, the first: {f}",
            report.trainer_failures.len()
        );
    }
    Ok(report.test.tracking_error)
}

/// Tunes `row` on the task's validation trajectories, then runs its seeds on the test ones.
pub fn run_item(env: &Env, row: &Row, name: &str, task: &OnlineTask) -> Result<ItemResult> {
    let p = env.profile;
    let tuning = if row.tunes_lr() {
        tune_grid(p, |lr, seed| {
            tracking(env, &config(env, row, task, &task.validation, lr, seed)?)
        })
    } else {
        Vec::new()
    };
    let lr = row.tunes_lr().then(|| choose_lr(&tuning)).transpose();
    let mut runs = Vec::new();
    for seed in 0..p.seeds as u64 {
        let mut run = SeedRun::new(
            seed,
            task.train.clone(),
            lr.as_ref().ok().copied().flatten(),
        );
        let outcome = (|| -> Result<f64> {
            let lr = match &lr {
                Ok(l) => l.unwrap_or(delan_control::LearnerTraining::default().lr),
                Err(e) => anyhow::bail!("tuning: {e:#}"),
            };
            let t = std::time::Instant::now();
            let e = tracking(env, &config(env, row, task, &task.test, lr, seed)?)?;
            run.train_seconds = t.elapsed().as_secs_f64();
            Ok(e)
        })();
        match outcome {
            Ok(e) => {
                run.scores.insert(
                    "test".into(),
                    Score {
                        error: e,
                        ..Score::default()
                    },
                );
            }
            Err(e) => run.error = Some(format!("{e:#}")),
        }
        runs.push(run);
    }
    Ok(ItemResult {
        row: row.name.clone(),
        task: format!("online-{name}"),
        tuning,
        lr: lr.ok().flatten(),
        runs,
    })
}
