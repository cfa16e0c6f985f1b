//! `seeding` (thesis 4.4): how often the ReLU diagonal of L dies, against SoftPlus.
//!
//! L_ii = act(l_d,i(q)) + offset. With ReLU, a diagonal unit whose pre-activation is
//! negative on every training sample outputs exactly 0, passes no gradient, and H's row and
//! column i are then only eps: the joint's inertia is lost. A unit counts as dead when
//! act(l_d,i) stays below the profile's `seeding_dead_below` over all training samples (the thesis' "stuck at the offset").
use super::common::{choose, epochs_for_steps, OFFLINE_LR};
use super::plot::{self, colors};
use super::report::Claim;
use super::Ctx;
use anyhow::{Context, Result};
use candle_core::{DType, Tensor};
use delan_core::train::metrics::evaluate;
use delan_core::train::{TrainConfig, Trainer};
use delan_core::{
    Activation, Features, InverseDynamics, MassMatrixConfig, Model, ModelConfig, NetworkConfig,
    PriorConfig, Samples, Trajectory,
};
use serde::{Deserialize, Serialize};
use std::path::Path;

const ACTIVATIONS: [&str; 2] = ["relu", "softplus"];

/// One seed of one diagonal activation: dead joints before and after training.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SeedRun {
    pub activation: String,
    pub seed: u64,
    /// Joints (0-based) whose diagonal unit is dead at initialisation.
    pub dead_at_init: Vec<usize>,
    /// ... and after training.
    pub dead_after: Vec<usize>,
    /// Per joint: the largest act(l_d) over the training samples after training.
    pub max_diag_after: Vec<f64>,
    pub train_mse: f64,
    pub test_mse: f64,
}

/// The `seeding` experiment: every (activation, seed) run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Seeding {
    pub train: Vec<String>,
    pub test: Vec<String>,
    pub steps: usize,
    /// The activation below which a unit counted as dead (the profile's criterion).
    #[serde(default = "first_edition_dead")]
    pub dead_below: f64,
    pub runs: Vec<SeedRun>,
}

/// The threshold of results written before it was a profile field.
fn first_edition_dead() -> f64 {
    1e-6
}

/// The thesis' DeLaN (its prior, ReLU hidden layers) with the diagonal `activation`.
fn config(activation: &str) -> Result<ModelConfig> {
    Ok(ModelConfig::Delan {
        network: NetworkConfig {
            n_dof: 2,
            width: 64,
            depth: 2,
            activation: Activation::Relu,
        },
        features: Features::Raw,
        prior: PriorConfig::thesis(MassMatrixConfig {
            diag_activation: activation.parse()?,
            ..MassMatrixConfig::default()
        }),
    })
}

/// Per joint: max over samples of the diagonal head's activated output.
fn max_diag(model: &Model, s: &Samples) -> Result<Vec<f64>> {
    let d = model.as_delan().context("a DeLaN")?;
    let q = Tensor::from_slice(&s.q, (s.len(), s.n_dof), model.params().device())?
        .to_dtype(model.params().dtype())?;
    let at = d
        .prior()
        .heads(s.n_dof)
        .iter()
        .position(|h| h.name == "l_d")
        .context("the prior has a diagonal head l_d")?;
    let heads = d.heads(&q)?;
    let ld = heads[at].value.to_dtype(DType::F64)?.max(0)?;
    Ok(ld.to_vec1()?)
}

fn dead(max: &[f64], below: f64) -> Vec<usize> {
    (0..max.len()).filter(|&j| max[j] < below).collect()
}

/// Trains DeLaN with a ReLU and a SoftPlus diagonal for every seed.
pub fn run(ctx: &Ctx) -> Result<Seeding> {
    let p = &ctx.profile;
    let seeds = p.seeding_seeds.max(20);
    let test_labels = ["a", "d", "e"].map(String::from).to_vec();
    let pool: Vec<String> = ctx
        .data
        .labels()
        .into_iter()
        .map(String::from)
        .filter(|l| !test_labels.contains(l))
        .collect();
    // The training set of offline-validation: six characters in one small task-space
    // region, the thesis' condition (1).
    let train_labels = choose(&pool, 6, 0);
    let pick = |ls: &[String]| -> Result<Samples> {
        let t: Vec<&Trajectory> = ls
            .iter()
            .map(|l| {
                ctx.data
                    .get(l)
                    .with_context(|| format!("no character '{l}'"))
            })
            .collect::<Result<_>>()?;
        Ok(Samples::from_trajectories(&t)?)
    };
    let train = pick(&train_labels)?;
    let test = pick(&test_labels)?;
    let jobs: Vec<(&str, u64)> = ACTIVATIONS
        .iter()
        .flat_map(|a| (0..seeds as u64).map(move |s| (*a, s)))
        .collect();
    let steps = p.seeding_steps;
    let below = p.criteria.seeding_dead_below;
    let runs = ctx.par_map(
        "ReLU and SoftPlus diagonals over seeds",
        &jobs,
        |&(act, seed)| {
            let model = Model::new(&config(act)?, &ctx.catalog.registry, DType::F32, seed)?;
            let init = max_diag(&model, &train)?;
            let cfg = TrainConfig {
                epochs: epochs_for_steps(steps, train.len(), 512),
                lr: OFFLINE_LR,
                seed,
                ..TrainConfig::default()
            };
            let mut trainer = Trainer::new(&model, &cfg)?;
            let objective = trainer.objective(&model, &train)?;
            while trainer.steps < steps {
                trainer.epoch(&model, &train, &objective)?;
            }
            let after = max_diag(&model, &train)?;
            Ok(SeedRun {
                activation: act.into(),
                seed,
                dead_at_init: dead(&init, below),
                dead_after: dead(&after, below),
                max_diag_after: after,
                train_mse: evaluate(&model, &train)?.torque_mse,
                test_mse: evaluate(&model, &test)?.torque_mse,
            })
        },
    )?;
    Ok(Seeding {
        train: train_labels,
        test: test_labels,
        steps,
        dead_below: below,
        runs,
    })
}

/// (share dead at init, share dead after training, seeds) of one activation.
fn shares(s: &Seeding, act: &str) -> (f64, f64, usize) {
    let r: Vec<&SeedRun> = s.runs.iter().filter(|r| r.activation == act).collect();
    let n = r.len().max(1) as f64;
    (
        r.iter().filter(|r| !r.dead_at_init.is_empty()).count() as f64 / n,
        r.iter().filter(|r| !r.dead_after.is_empty()).count() as f64 / n,
        r.len(),
    )
}

/// Shares of seeds with a dead diagonal entry, at initialisation and after training.
pub fn plot(s: &Seeding, path: &Path) -> Result<()> {
    let cats = vec![
        "dead at initialisation".to_string(),
        format!("dead after {} steps", s.steps),
    ];
    let groups: Vec<(String, _, Vec<f64>)> = ACTIVATIONS
        .iter()
        .map(|a| {
            let (i, t, n) = shares(s, a);
            let color = if *a == "relu" {
                colors::ORANGE
            } else {
                colors::DELAN
            };
            (
                format!(
                    "{} diagonal ({n} seeds)",
                    if *a == "relu" { "ReLU" } else { "SoftPlus" }
                ),
                color,
                vec![100.0 * i, 100.0 * t],
            )
        })
        .collect();
    plot::bar_figure(
        path,
        "Seeds with a dead diagonal entry of L (thesis 4.4)",
        "seeds with a dead L_ii, %",
        &cats,
        &groups,
        100.0,
    )
}

/// ReLU dies for some seed after training, SoftPlus for none.
pub fn claims(s: &Seeding) -> Vec<Claim> {
    let (ri, ra, n) = shares(s, "relu");
    let (si, sa, _) = shares(s, "softplus");
    let med = |act: &str, dead: bool| {
        let v: Vec<f64> = s
            .runs
            .iter()
            .filter(|r| r.activation == act && r.dead_after.is_empty() != dead)
            .map(|r| r.test_mse)
            .collect();
        super::stats::median(&v)
    };
    vec![Claim::new(
        "seeding",
        "With a ReLU diagonal, some seeds leave a diagonal entry of L dead (stuck at the offset, no gradient); a SoftPlus diagonal does not (4.4)",
        format!(
            "{n} seeds: ReLU dead at init {:.0} %, after training {:.0} %; SoftPlus {:.0} % / {:.0} %. Median test torque MSE of ReLU seeds dead after training {:.2e}, alive {:.2e} (dead: activation below {:e} on every training sample; held if ReLU dies for some seed after training and SoftPlus never)",
            100.0 * ri,
            100.0 * ra,
            100.0 * si,
            100.0 * sa,
            med("relu", true),
            med("relu", false),
            s.dead_below
        ),
        ra > 0.0 && sa == 0.0,
    )]
}
