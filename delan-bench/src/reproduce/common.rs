//! Pieces the experiments share: model configurations, offline training to a step budget,
//! seeded choices of characters, and online runs that keep the executed paths.
use super::row::Row;
use super::Profile;
use anyhow::{Context, Result};
use candle_core::DType;
use delan_control::controller::{Execution, Phase};
use delan_control::{run_online_with, Catalog, Hooks, LearnerConfig, OnlineConfig, OnlineReport};
use delan_core::train::{LossKind, TrainConfig};
use delan_core::{
    Activation, Features, MassMatrixConfig, Model, ModelConfig, NetworkConfig, PriorConfig, Samples,
};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::rc::Rc;

/// Learning rate of the offline runs. The public code's 5e-4 needs far more steps than a
/// quick profile has; 1e-3 reached a 3x lower DeLaN test error in 5,000 steps on six
/// characters (and the FF-NN's improved as well), so both models get it.
pub const OFFLINE_LR: f64 = 1e-3;

/// The DeLaN rows of an experiment, by name: the thesis' architecture (the primary row,
/// which the claims judge), then `delan-<prior>` for each of the profile's `extra_priors`.
pub fn delan_rows(p: &Profile) -> Vec<Row> {
    std::iter::once(Row::Delan)
        .chain(p.activation_ablation.then_some(Row::DelanSoftplus))
        .chain(p.extra_priors.iter().map(|p| Row::delan(p)))
        .collect()
}

/// A prior of the run's catalog with its default settings; a prior the catalog lacks is an
/// error naming it and listing the catalog's priors.
pub fn prior_config(catalog: &Catalog, name: &str) -> Result<PriorConfig> {
    let entry = catalog
        .registry
        .entry(name)
        .with_context(|| format!("prior '{name}' (see `delan priors`)"))?;
    Ok(PriorConfig::new(name, (entry.default_config)()))
}

/// The offline models of the 2-dof experiments, width 64 and depth 2 (the public code's;
/// the thesis states none): `delan` is the thesis' DeLaN (its prior with the linear g head,
/// ReLU hidden layers as sec. 4.1 states for both networks, a SoftPlus diagonal as sec. 4.4
/// recommends, eps 0.01); `ffnn` the FF-NN of the same size with ReLU; `delan-<prior>` a
/// registered prior with its defaults and the public PyTorch code's SoftPlus hidden layers
/// (`delan-energy` is `delan train`'s default).
pub fn two_link_model(catalog: &Catalog, row: &Row) -> Result<ModelConfig> {
    let network = |activation| NetworkConfig {
        n_dof: 2,
        width: 64,
        depth: 2,
        activation,
    };
    Ok(match row {
        Row::Ffnn => ModelConfig::Ffnn {
            network: network(Activation::Relu),
        },
        Row::Delan | Row::DelanSoftplus => ModelConfig::Delan {
            network: network(if *row == Row::DelanSoftplus {
                Activation::SOFTPLUS
            } else {
                Activation::Relu
            }),
            features: Features::Raw,
            prior: PriorConfig::thesis(MassMatrixConfig::default()),
        },
        Row::DelanPrior(p) => ModelConfig::Delan {
            network: network(Activation::SOFTPLUS),
            features: Features::Raw,
            prior: prior_config(catalog, p)?,
        },
        other => anyhow::bail!("unknown model row '{other}' (ffnn, delan, delan-<prior>)"),
    })
}

/// Epochs that give at least `steps` gradient steps on `len` samples with batches of `batch`
/// and the last partial batch dropped (a set smaller than a batch is one batch).
pub fn epochs_for_steps(steps: usize, len: usize, batch: usize) -> usize {
    let per_epoch = if len <= batch { 1 } else { len / batch };
    steps.div_ceil(per_epoch).max(1)
}

/// Trains a fresh model of `config` (its prior from `catalog`) on `train` for `steps`
/// gradient steps.
pub fn train_offline(
    catalog: &Catalog,
    config: &ModelConfig,
    train: &Samples,
    steps: usize,
    lr: f64,
    loss: LossKind,
    seed: u64,
) -> Result<(Model, delan_core::train::TrainReport)> {
    let model = Model::new(config, &catalog.registry, DType::F32, seed)?;
    let batch = 512;
    let cfg = TrainConfig {
        epochs: epochs_for_steps(steps, train.len(), batch),
        batch_size: batch,
        lr,
        loss,
        seed,
        ..TrainConfig::default()
    };
    let report =
        delan_core::train(&model, train, None, &cfg, &mut |_| {}).context("offline training")?;
    Ok((model, report))
}

/// `n` of `pool`, drawn without replacement by a generator seeded from (`seed`, `n`), in
/// pool order.
pub fn choose(pool: &[String], n: usize, seed: u64) -> Vec<String> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(n as u64));
    let mut picked: Vec<&String> = pool.choose_multiple(&mut rng, n.min(pool.len())).collect();
    picked.sort_by_key(|s| pool.iter().position(|p| p == *s));
    picked.into_iter().cloned().collect()
}

/// Concatenates sample sets of one robot; an empty list is an error.
pub fn concat(parts: &[Samples]) -> Result<Samples> {
    let mut parts = parts.iter();
    let Some(first) = parts.next() else {
        anyhow::bail!("no samples were collected");
    };
    let mut out = first.clone();
    for p in parts {
        out.append(p)?;
    }
    Ok(out)
}

/// A test-phase execution kept for figures: joint positions, desired and measured.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct KeptExecution {
    pub label: String,
    pub n_dof: usize,
    pub dt: f64,
    pub q_des: Vec<f64>,
    pub q: Vec<f64>,
}

/// Runs an online experiment (its robot and learner from `catalog`); `keep` decides which
/// test-phase executions are returned, and `collect` (stride) hands back every execution's
/// samples as training data.
pub fn online(
    catalog: &Catalog,
    cfg: &OnlineConfig,
    keep: impl Fn(&Execution) -> bool + 'static,
    collect: Option<usize>,
) -> Result<(OnlineReport, Vec<KeptExecution>, Vec<Samples>)> {
    let kept = Rc::new(RefCell::new(Vec::new()));
    let samples = Rc::new(RefCell::new(Vec::new()));
    let (k2, s2) = (kept.clone(), samples.clone());
    let hooks = Hooks {
        on_execution: Some(Box::new(move |ex: &Execution| {
            if ex.phase == Phase::Test && keep(ex) {
                k2.borrow_mut().push(KeptExecution {
                    label: ex.label.clone(),
                    n_dof: ex.n_dof,
                    dt: ex.dt,
                    q_des: ex.q_des.clone(),
                    q: ex.q.clone(),
                });
            }
            if let Some(stride) = collect {
                s2.borrow_mut().push(ex.samples(stride));
            }
        })),
        ..Hooks::default()
    };
    let report = run_online_with(cfg, catalog, hooks)
        .with_context(|| format!("online run ({:?} on {})", cfg.model, cfg.robot))?;
    let kept = std::mem::take(&mut *kept.borrow_mut());
    let samples = std::mem::take(&mut *samples.borrow_mut());
    Ok((report, kept, samples))
}

/// Tip positions of the two-link arm `model` in its plane of motion (y, z), every
/// `stride`-th sample.
pub fn two_link_task_space(
    model: &delan_sim::Model,
    q: &[f64],
    stride: usize,
) -> Result<Vec<[f64; 2]>> {
    let mut data = delan_sim::Data::new(model);
    let mut out = Vec::new();
    for qi in q.chunks(2).step_by(stride.max(1)) {
        let x = delan_sim::algorithms::kinematics::frame_placement(model, &mut data, qi, "tip")
            .context("the two-link arm has a 'tip' frame")?;
        out.push([x.translation[1], x.translation[2]]);
    }
    Ok(out)
}

/// The online learner of `model` in the experiments: the robot's default learner with the
/// profile's budget and the row's prior: the thesis prior (g head) with the robot's
/// mass-matrix settings for `delan`, the named prior for `delan-<prior>` (the robot's own
/// settings where it is the robot's default prior). The hidden layers are ReLU for `delan`
/// and `ffnn` (sec. 4.1), the robot learner's SoftPlus for the additional rows. The
/// learning rate is the profile's `[tuned.<robot>]` entry for the row where it has one
/// (chosen on validation cosines, [`super::tune`]), else the robot's.
pub(crate) fn learner(
    catalog: &Catalog,
    p: &Profile,
    robot: &str,
    model: &Row,
) -> Result<LearnerConfig> {
    let mut l = learner_untuned(catalog, p, robot, model)?;
    // The ablation changes the hidden layers only, so it runs at the primary row's rate
    // (`--tune` tunes no rate of its own, [`super::tune::rows`]).
    let rate_of = if *model == Row::DelanSoftplus {
        Row::Delan
    } else {
        model.clone()
    };
    if let Some(lr) = p.tuned.get(robot).and_then(|t| t.get(&rate_of.to_string())) {
        l.training.lr = *lr;
    }
    Ok(l)
}

/// [`learner`] with the robot's learning rate, whatever the profile's `[tuned]` table says.
pub(crate) fn learner_untuned(
    catalog: &Catalog,
    p: &Profile,
    robot: &str,
    row: &Row,
) -> Result<LearnerConfig> {
    let r = catalog.robot(robot)?;
    let base = r.learner.clone();
    let prior = match row {
        Row::Delan | Row::DelanSoftplus => {
            delan_core::PriorConfig::thesis(base.prior.mass().unwrap_or_default())
        }
        Row::DelanPrior(name) if *name == base.prior.name => base.prior.clone(),
        // The prior with the robot's mass-matrix settings, as the robot's own learner and
        // friction-prior's rows resolve it.
        Row::DelanPrior(name) => r.prior(&catalog.registry, name, None)?,
        _ => base.prior.clone(),
    };
    // The thesis' networks (sec. 4.1) have ReLU hidden layers, DeLaN's and the FF-NN's, as
    // offline ([`two_link_model`]); the additional DeLaN rows keep the robot
    // learner's SoftPlus, the public code's.
    let mut network = base.network;
    match row {
        Row::Delan | Row::Ffnn => network.activation = Activation::Relu,
        Row::DelanSoftplus => network.activation = Activation::SOFTPLUS,
        _ => {}
    }
    Ok(LearnerConfig {
        steps_per_trajectory: Some(p.online_steps),
        network,
        prior,
        ..base
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_thesis_architecture_is_the_primary_row() {
        let ModelConfig::Delan { network, prior, .. } =
            two_link_model(&Catalog::builtin(), &Row::Delan).unwrap()
        else {
            panic!("a DeLaN")
        };
        assert_eq!(prior.name, "thesis");
        assert_eq!(network.activation, Activation::Relu);
        assert_eq!(
            prior.mass().unwrap().diag_activation,
            Activation::SOFTPLUS,
            "SoftPlus diagonal (thesis 4.4)"
        );
        let ModelConfig::Delan { network, prior, .. } =
            two_link_model(&Catalog::builtin(), &Row::delan("energy")).unwrap()
        else {
            panic!("a DeLaN")
        };
        assert_eq!(
            (prior.name.as_str(), network.activation),
            ("energy", Activation::SOFTPLUS)
        );
        assert!(matches!(
            two_link_model(&Catalog::builtin(), &Row::Ffnn).unwrap(),
            ModelConfig::Ffnn { network } if network.activation == Activation::Relu
        ));
        let e = format!(
            "{:#}",
            two_link_model(&Catalog::builtin(), &Row::delan("nope")).unwrap_err()
        );
        assert!(e.contains("prior 'nope'"), "{e}");
        assert!(two_link_model(&Catalog::builtin(), &Row::named("gpr")).is_err());
        let mut p = Profile::named("test").unwrap();
        p.extra_priors = vec!["energy".into(), "friction".into()];
        p.activation_ablation = false;
        assert_eq!(
            delan_rows(&p),
            [Row::Delan, Row::delan("energy"), Row::delan("friction")]
        );
        // The ablation sits right after the row it ablates; it is the thesis' DeLaN with
        // SoftPlus hidden layers and nothing else changed.
        p.activation_ablation = true;
        assert_eq!(delan_rows(&p)[..2], [Row::Delan, Row::DelanSoftplus]);
        let (
            ModelConfig::Delan {
                network: a,
                prior: pa,
                features: fa,
            },
            ModelConfig::Delan {
                network: b,
                prior: pb,
                features: fb,
            },
        ) = (
            two_link_model(&Catalog::builtin(), &Row::Delan).unwrap(),
            two_link_model(&Catalog::builtin(), &Row::DelanSoftplus).unwrap(),
        )
        else {
            panic!("two DeLaNs")
        };
        assert_eq!((pa, fa, a.width, a.depth), (pb, fb, b.width, b.depth));
        assert_eq!(
            (a.activation, b.activation),
            (Activation::Relu, Activation::SOFTPLUS)
        );
        let c = Catalog::builtin();
        for robot in ["two-link", "wam7"] {
            let (d, s) = (
                learner(&c, &p, robot, &Row::Delan).unwrap(),
                learner(&c, &p, robot, &Row::DelanSoftplus).unwrap(),
            );
            assert_eq!(d.prior, s.prior, "{robot}");
            assert_eq!(
                d.training.lr, s.training.lr,
                "{robot}: the primary row's rate"
            );
            assert_eq!(
                (d.network.activation, s.network.activation),
                (Activation::Relu, Activation::SOFTPLUS)
            );
        }
    }

    #[test]
    fn step_budget_to_epochs() {
        assert_eq!(epochs_for_steps(100, 145, 512), 100);
        assert_eq!(epochs_for_steps(100, 1100, 512), 50);
        assert_eq!(epochs_for_steps(101, 1100, 512), 51);
    }

    #[test]
    fn choice_is_seeded_and_without_replacement() {
        let pool: Vec<String> = "abcdefghij".chars().map(String::from).collect();
        let a = choose(&pool, 4, 7);
        assert_eq!(a, choose(&pool, 4, 7));
        assert_eq!(a.len(), 4);
        let mut d = a.clone();
        d.dedup();
        assert_eq!(d.len(), 4);
        assert_ne!(a, choose(&pool, 4, 8));
    }

    #[test]
    fn tip_of_the_stretched_arm() {
        // q = 0 stretches the arm along +y, so the tip is at (l1 + l2, 0); q1 = pi/2 lifts
        // it straight up to (0, l1 + l2).
        let arm = Catalog::builtin()
            .robot("two-link")
            .unwrap()
            .model()
            .unwrap();
        let p = two_link_task_space(&arm, &[0.0, 0.0], 1).unwrap();
        assert!(p[0][1].abs() < 1e-12 && p[0][0] > 1.0, "{p:?}");
        let lifted = two_link_task_space(&arm, &[std::f64::consts::FRAC_PI_2, 0.0], 1).unwrap();
        assert!((lifted[0][0]).abs() < 1e-9, "{lifted:?}");
        assert!((lifted[0][1] - p[0][0]).abs() < 1e-9, "{lifted:?}");
    }
}
