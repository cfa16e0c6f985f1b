//! `wam-components` (thesis 4.3.2, fig. 4.6): DeLaN trained offline, on the superimposed
//! torque alone, on real-like WAM data; its torque components against the analytical
//! model's.
//!
//! "Real-like" is the thesis' real robot as far as a simulator can stand in for it: the
//! `wam-like` plant (cable-drive friction and inertias 10 % off the URDF's, seeded per run),
//! executed under PD + the nominal RNE feed-forward on the cosines at the profile's
//! friction-residual scales, with Gaussian sensor noise on the measured q, qd, qdd
//! ([`NOISE`]: the benchmark's WAM level). The analytical model is RNE with the nominal URDF,
//! so, as on the real WAM, its parameters are not the plant's and it knows no friction.
//! Both models are evaluated at the measured (noisy) states of held-out executions (cos_1 at
//! every scale; cos_0 trains), as the thesis could only evaluate them; the simulator also
//! gives what the real robot could not: the plant's true components at the true states,
//! which the JSON and the report show beside the comparison the claim judges.
use super::common::{learner, train_offline};
use super::friction::{executions, plant, split_by_cosine, STRIDE};
use super::offline::Components;
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::stats::{median, median_at, paired_bootstrap, sig, Criterion};
use super::{Criteria, Ctx};
use anyhow::{Context, Result};
use delan_control::{ModelKind, NoiseSpec, PlantConfig};
use delan_core::dataset::column_variance;
use delan_core::train::metrics::{mse, predict};
use delan_core::Samples;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The sensor noise on the measured q (rad), qd (rad/s) and qdd (rad/s^2): the WAM level of
/// the benchmark's cosine data (`bench-quick.toml`), fixed before this experiment's first run.
pub const NOISE: NoiseSpec = NoiseSpec {
    q_std: 0.001,
    qd_std: 0.01,
    qdd_std: 0.1,
};

/// ChaCha stream of the run seed for this experiment's sensor noise (the plant's inertias
/// use stream 1, its own sensor noise stream 2).
const NOISE_STREAM: u64 = 7;

/// The component names, in [`Components`] order.
pub const NAMES: [&str; 4] = ["tau", "H qdd", "c", "g"];

/// One seed: normalised errors per component ([`NAMES`] order), each the MSE summed over
/// joints divided by the summed variance of the reference component over the test samples.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SeedResult {
    pub seed: u64,
    pub train_samples: usize,
    pub test_samples: usize,
    /// DeLaN against the analytical model's components (the comparison fig. 4.6 shows; `tau`
    /// is the analytical model's total torque).
    pub delan_vs_analytic: [f64; 4],
    /// DeLaN against the plant's true components (`tau`: the applied torque, friction
    /// included).
    pub delan_vs_truth: [f64; 4],
    /// The analytical model against the plant's true components.
    pub analytic_vs_truth: [f64; 4],
    /// Torque MSE (summed over joints) against the applied torque: DeLaN and the analytical
    /// model.
    pub delan_torque_mse: f64,
    pub analytic_torque_mse: f64,
    pub train_seconds: f64,
    /// Seed 0's first held-out execution as time series, for the figure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub series: Option<ComponentSeries>,
}

/// One execution's components over time: the plant's truth, DeLaN's and the analytical
/// model's.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ComponentSeries {
    pub label: String,
    /// Time, s.
    pub t: Vec<f64>,
    /// Whether the desired trajectory moves each joint (the figure draws those).
    pub moving: Vec<bool>,
    pub truth: Components,
    pub delan: Components,
    pub analytic: Components,
}

/// The `wam-components` experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WamComponents {
    pub robot: String,
    pub plant: PlantConfig,
    pub noise: NoiseSpec,
    pub scales: Vec<f64>,
    pub steps: usize,
    pub seeds: usize,
    pub lr: f64,
    pub results: Vec<SeedResult>,
}

/// Row-major (samples, n) component arrays of one set of samples.
struct Parts {
    torque: Vec<f64>,
    inertial: Vec<f64>,
    coriolis: Vec<f64>,
    gravity: Vec<f64>,
}

impl Parts {
    fn get(&self, k: usize) -> &[f64] {
        [&self.torque, &self.inertial, &self.coriolis, &self.gravity][k]
    }

    fn components(&self, n: usize, range: std::ops::Range<usize>) -> Components {
        let cut = |v: &[f64]| v[range.start * n..range.end * n].to_vec();
        Components::from_rows(
            n,
            &cut(&self.torque),
            &cut(&self.inertial),
            &cut(&self.coriolis),
            &cut(&self.gravity),
        )
    }
}

/// The rigid-body components of `model` at the states of `s`: H(q) qdd (CRBA), c = the
/// nonlinear effects minus g, g(q); `torque` their sum.
fn rigid_body(model: &delan_sim::Model, s: &Samples) -> Parts {
    let n = s.n_dof;
    let mut data = delan_sim::Data::new(model);
    let mut p = Parts {
        torque: Vec::with_capacity(s.q.len()),
        inertial: Vec::with_capacity(s.q.len()),
        coriolis: Vec::with_capacity(s.q.len()),
        gravity: Vec::with_capacity(s.q.len()),
    };
    for i in 0..s.len() {
        let r = i * n..(i + 1) * n;
        let (q, qd, qdd) = (&s.q[r.clone()], &s.qd[r.clone()], &s.qdd[r]);
        let m = delan_sim::crba(model, &mut data, q).clone();
        let g = delan_sim::gravity(model, &mut data, q).clone();
        let nle = delan_sim::nonlinear_effects(model, &mut data, q, qd).clone();
        for j in 0..n {
            let mqdd: f64 = (0..n).map(|k| m[(j, k)] * qdd[k]).sum();
            p.inertial.push(mqdd);
            p.coriolis.push(nle[j] - g[j]);
            p.gravity.push(g[j]);
            p.torque.push(mqdd + nle[j]);
        }
    }
    p
}

/// `s` as the sensors measured it: Gaussian noise of [`NOISE`] on q, qd and qdd (the torque
/// is the applied command, known exactly).
fn measured(s: &Samples, rng: &mut ChaCha8Rng) -> Samples {
    let mut out = s.clone();
    for (v, std) in [
        (&mut out.q, NOISE.q_std),
        (&mut out.qd, NOISE.qd_std),
        (&mut out.qdd, NOISE.qdd_std),
    ] {
        for x in v.iter_mut() {
            let z: f64 = StandardNormal.sample(rng);
            *x += std * z;
        }
    }
    out
}

/// Sum over joints of the MSE of `pred` against `reference`, over the summed variance of
/// `reference`'s columns.
fn normalised(pred: &[f64], reference: &[f64], n: usize) -> f64 {
    mse(pred, reference, n) / column_variance(reference, n).iter().sum::<f64>()
}

fn run_seed(ctx: &Ctx, seed: u64) -> Result<SeedResult> {
    let wam = plant(ctx, "friction")?;
    let (runs, moving) = executions(ctx, &wam, seed)?;
    let first_test = runs
        .iter()
        .find(|(l, _)| l.starts_with("cos_1"))
        .map(|(l, s)| (l.clone(), s.len()))
        .context("wam-components: no cos_1 execution")?;
    let (train, test) = split_by_cosine(runs);
    let (train, test) = (
        super::common::concat(&train)?,
        super::common::concat(&test)?,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(NOISE_STREAM);
    let (train_m, test_m) = (measured(&train, &mut rng), measured(&test, &mut rng));
    let robot = ctx.catalog.robot("wam7")?;
    let plant_model = robot.perturbed_model(
        wam.inertia_perturbation,
        seed,
        delan_control::config::PLANT_INERTIA_STREAM,
    )?;
    // The truth at the true states; the analytical model where it would be evaluated, at
    // the measured ones.
    let mut truth = rigid_body(&plant_model, &test);
    truth.torque.clone_from(&test.tau);
    let analytic = rigid_body(&robot.model()?, &test_m);
    let learner = learner(&ctx.catalog, &ctx.profile, "wam7", &Row::Delan)?;
    let n = test.n_dof;
    let model_cfg =
        delan_control::online::NetworkLearner::model_config(ModelKind::Delan, n, &learner)?;
    let (model, report) = train_offline(
        &ctx.catalog,
        &model_cfg,
        &train_m,
        ctx.profile.friction_steps,
        learner.training.lr,
        learner.training.loss,
        seed,
    )?;
    let p = predict(&model, &test_m)?;
    let delan = Parts {
        torque: p.torque,
        inertial: p.inertial,
        coriolis: p.coriolis,
        gravity: p.gravity,
    };
    let each = |a: &Parts, b: &Parts| -> [f64; 4] {
        std::array::from_fn(|k| normalised(a.get(k), b.get(k), n))
    };
    let series = (seed == 0).then(|| {
        let len = first_test.1;
        ComponentSeries {
            label: first_test.0.clone(),
            t: (0..len)
                .map(|i| (i * STRIDE) as f64 / delan_control::OnlineConfig::default().control_hz)
                .collect(),
            moving: moving.clone(),
            truth: truth.components(n, 0..len),
            delan: delan.components(n, 0..len),
            analytic: analytic.components(n, 0..len),
        }
    });
    Ok(SeedResult {
        seed,
        train_samples: train_m.len(),
        test_samples: test_m.len(),
        delan_vs_analytic: each(&delan, &analytic),
        delan_vs_truth: each(&delan, &truth),
        analytic_vs_truth: each(&analytic, &truth),
        delan_torque_mse: mse(&delan.torque, &test.tau, n),
        analytic_torque_mse: mse(&analytic.torque, &test.tau, n),
        train_seconds: report.train_seconds,
        series,
    })
}

/// Per seed: collects the data, trains DeLaN on cos_0's measured samples, compares on
/// cos_1's.
pub fn run(ctx: &Ctx) -> Result<WamComponents> {
    let seeds = ctx.profile.seeds;
    let jobs: Vec<u64> = (0..seeds as u64).collect();
    let results = ctx.par_map("DeLaN on real-like WAM data", &jobs, |seed| {
        run_seed(ctx, *seed)
    })?;
    Ok(WamComponents {
        robot: "wam7".into(),
        plant: plant(ctx, "friction")?,
        noise: NOISE,
        scales: ctx.profile.friction_scales.clone(),
        steps: ctx.profile.friction_steps,
        seeds,
        lr: learner(&ctx.catalog, &ctx.profile, "wam7", &Row::Delan)?
            .training
            .lr,
        results,
    })
}

/// Fig. 4.6: per moving joint, the applied torque and its components over seed 0's first
/// held-out execution: the plant's truth (black), DeLaN (red), the analytical model
/// (purple).
pub fn plot(w: &WamComponents, path: &Path) -> Result<()> {
    let Some(s) = w.results.iter().find_map(|r| r.series.as_ref()) else {
        anyhow::bail!("no time series to draw");
    };
    let titles = [
        "torque tau (applied)",
        "inertial H qdd",
        "Coriolis and centripetal c",
        "gravity g",
    ];
    let mut panels = Vec::new();
    let joints: Vec<usize> = (0..s.moving.len()).filter(|&j| s.moving[j]).collect();
    for (k, title) in titles.iter().enumerate() {
        for &j in &joints {
            let line = |c: &Components| -> Vec<(f64, f64)> {
                s.t.iter()
                    .copied()
                    .zip(c.get(k)[j].iter().copied())
                    .collect()
            };
            panels.push(Panel {
                title: format!("{title}, joint {}", j + 1),
                x_label: format!("time, s ({})", s.label),
                y_label: format!("{}, N m", NAMES[k]),
                series: vec![
                    Series::line(
                        if k == 0 {
                            "applied (truth)"
                        } else {
                            "plant's truth"
                        },
                        colors::TRUTH,
                        line(&s.truth),
                    ),
                    Series::line("DeLaN", colors::DELAN, line(&s.delan)),
                    Series::line(
                        "analytical model (nominal RNE)",
                        colors::RNE,
                        line(&s.analytic),
                    ),
                ],
                ..Panel::default()
            });
        }
    }
    plot::line_figure(
        path,
        "DeLaN trained on real-like WAM data (friction, 10 % inertia error, sensor noise): components against the analytical model (thesis fig. 4.6)",
        &panels,
        joints.len().max(1),
        (560, 300),
    )
}

/// "The learned model is close to the analytical model while also following the real
/// dynamics" (4.3.2): each of DeLaN's components H qdd, c, g within
/// `validation_normalised_mse_max` of the analytical model's (MSE over the variance of the
/// analytical component: the threshold of 4.2.1's "match closely"), and DeLaN's torque error
/// against the applied torque below the analytical model's; each the median over seeds
/// with its paired seed interval.
pub fn claims(w: &WamComponents, cr: &Criteria) -> Vec<Claim> {
    let max = cr.validation_normalised_mse_max;
    let seeds = w.results.len();
    let col = |f: &dyn Fn(&SeedResult) -> f64| -> Vec<f64> { w.results.iter().map(f).collect() };
    let list = |f: &dyn Fn(&SeedResult) -> [f64; 4]| {
        (1..4)
            .map(|k| format!("{} {}", NAMES[k], sig(median(&col(&|r| f(r)[k])))))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut tests: Vec<Test> = (1..4)
        .map(|k| {
            let v = col(&|r| r.delan_vs_analytic[k]);
            Test::new(
                format!(
                    "median MSE / variance of DeLaN's {} against the analytical model's",
                    NAMES[k]
                ),
                paired_bootstrap(seeds, |pick| median_at(&v, pick)),
                Criterion::Below(max),
            )
        })
        .collect();
    let (d, a) = (
        col(&|r| r.delan_torque_mse),
        col(&|r| r.analytic_torque_mse),
    );
    tests.push(Test::new(
        "DeLaN / analytical model median torque MSE against the applied torque",
        paired_bootstrap(seeds, |pick| median_at(&d, pick) / median_at(&a, pick)),
        Criterion::Below(1.0),
    ));
    vec![Claim::judged(
        "wam-components",
        "Trained end to end on the superimposed torque of real-like WAM data, DeLaN's components are close to the analytical model's while its torque follows the real dynamics more closely (4.3.2, fig. 4.6)",
        format!(
            "{seeds} seeds, {} test samples each (cos_1 at {:?}x), sensor noise q {} rad, qd {} rad/s, qdd {} rad/s^2. Median MSE / variance against the analytical model's component: {} (held if each is below {max}, 4.2.1's threshold); torque MSE against the applied torque: DeLaN {}, analytical model {} (held if DeLaN's is lower). Against the plant's true components (which the real robot cannot give): DeLaN {}; analytical model {}",
            w.results.first().map_or(0, |r| r.test_samples),
            w.scales,
            w.noise.q_std,
            w.noise.qd_std,
            w.noise.qdd_std,
            list(&|r| r.delan_vs_analytic),
            sig(median(&d)),
            sig(median(&a)),
            list(&|r| r.delan_vs_truth),
            list(&|r| r.analytic_vs_truth),
        ),
        tests,
    )]
}

#[cfg(test)]
mod tests {
    use super::super::report::Verdict;
    use super::*;

    fn result(seed: u64, vs_analytic: [f64; 4], delan: f64, analytic: f64) -> SeedResult {
        SeedResult {
            seed,
            train_samples: 10,
            test_samples: 10,
            delan_vs_analytic: vs_analytic,
            delan_vs_truth: [0.0; 4],
            analytic_vs_truth: [0.0; 4],
            delan_torque_mse: delan,
            analytic_torque_mse: analytic,
            train_seconds: 0.0,
            series: None,
        }
    }

    fn experiment(results: Vec<SeedResult>) -> WamComponents {
        WamComponents {
            robot: "wam7".into(),
            plant: PlantConfig::default(),
            noise: NOISE,
            scales: vec![1.0],
            steps: 1,
            seeds: results.len(),
            lr: 1e-3,
            results,
        }
    }

    #[test]
    fn every_component_must_be_close_and_the_torque_closer() {
        let cr = super::super::Profile::named("quick").unwrap().criteria;
        let max = cr.validation_normalised_mse_max;
        let close = [0.5, 0.2 * max, 0.5 * max, 0.1 * max];
        let ok = experiment((0..3).map(|s| result(s, close, 1.0, 2.0)).collect());
        let c = claims(&ok, &cr);
        assert_eq!(c[0].verdict(), Verdict::Held, "{:?}", c[0].tests);
        // The total torque's own entry is not judged against the analytical model's: a
        // better torque must differ from the analytic one.
        assert_eq!(c[0].tests.len(), 4);
        // Coriolis twice the threshold on every seed: not held.
        let far = [0.5, 0.2 * max, 2.0 * max, 0.1 * max];
        let c = claims(
            &experiment((0..3).map(|s| result(s, far, 1.0, 2.0)).collect()),
            &cr,
        );
        assert_eq!(c[0].verdict(), Verdict::NotHeld);
        // Close components but a torque error above the analytical model's: not held.
        let c = claims(
            &experiment((0..3).map(|s| result(s, close, 3.0, 2.0)).collect()),
            &cr,
        );
        assert_eq!(c[0].verdict(), Verdict::NotHeld);
        assert!(
            c[0].measured.contains("DeLaN 3.00, analytical model 2.00"),
            "{}",
            c[0].measured
        );
    }

    /// The components against an independent path: RNE of the same states is their sum, and
    /// at rest the inertial and Coriolis terms vanish.
    #[test]
    fn the_rigid_body_components_add_up_to_rne() {
        let model = delan_control::Catalog::builtin()
            .robot("wam7")
            .unwrap()
            .model()
            .unwrap();
        let n = 7;
        let q: Vec<f64> = (0..2 * n).map(|i| 0.1 * i as f64 - 0.5).collect();
        let qd: Vec<f64> = (0..2 * n).map(|i| 0.3 - 0.05 * i as f64).collect();
        let mut qdd: Vec<f64> = (0..2 * n).map(|i| 0.2 * (i % 3) as f64).collect();
        let s = Samples {
            n_dof: n,
            q: q.clone(),
            qd: qd.clone(),
            qdd: qdd.clone(),
            tau: vec![0.0; 2 * n],
            truth: None,
        };
        let p = rigid_body(&model, &s);
        let mut data = delan_sim::Data::new(&model);
        for i in 0..2 {
            let r = i * n..(i + 1) * n;
            let tau = delan_sim::rnea(
                &model,
                &mut data,
                &q[r.clone()],
                &qd[r.clone()],
                &qdd[r.clone()],
            )
            .clone();
            for j in 0..n {
                let sum = p.inertial[i * n + j] + p.coriolis[i * n + j] + p.gravity[i * n + j];
                assert!((sum - tau[j]).abs() < 1e-10 * (1.0 + tau[j].abs()));
                assert!((p.torque[i * n + j] - tau[j]).abs() < 1e-10 * (1.0 + tau[j].abs()));
            }
        }
        qdd.iter_mut().for_each(|v| *v = 0.0);
        let rest = Samples {
            qd: vec![0.0; 2 * n],
            qdd,
            ..s
        };
        let p = rigid_body(&model, &rest);
        assert!(p
            .inertial
            .iter()
            .chain(&p.coriolis)
            .all(|v| v.abs() < 1e-12));
        assert!(p.gravity.iter().any(|v| v.abs() > 1.0));
    }

    #[test]
    fn the_noise_is_seeded_and_of_the_stated_size() {
        let n = 7;
        let s = Samples {
            n_dof: n,
            q: vec![0.0; 7000],
            qd: vec![0.0; 7000],
            qdd: vec![0.0; 7000],
            tau: vec![1.0; 7000],
            truth: None,
        };
        let mut a = ChaCha8Rng::seed_from_u64(3);
        let m = measured(&s, &mut a);
        let mut b = ChaCha8Rng::seed_from_u64(3);
        assert_eq!(m.q, measured(&s, &mut b).q);
        let std = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        for (v, want) in [
            (&m.q, NOISE.q_std),
            (&m.qd, NOISE.qd_std),
            (&m.qdd, NOISE.qdd_std),
        ] {
            assert!((std(v) / want - 1.0).abs() < 0.05, "{} vs {want}", std(v));
        }
        assert_eq!(m.tau, s.tau, "the applied torque is known exactly");
    }
}
