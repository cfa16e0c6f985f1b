//! The offline experiments on the character dataset: `offline-validation` (thesis 4.2.1,
//! fig. 4.2 a-d) and `offline-sample-size` (fig. 4.2 e).
use super::common::{choose, delan_rows, train_offline, two_link_model, OFFLINE_LR};
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::splits::OFFLINE_VALIDATION_TEST;
use super::stats::{
    band_point, by_seed, fitted_growth, median, median_at, paired_bootstrap, Criterion,
};
use super::{Criteria, Ctx};
use anyhow::{Context, Result};
use delan_core::dataset::column_variance;
use delan_core::train::metrics::{evaluate, predict, Metrics};
use delan_core::train::LossKind;
use delan_core::{Samples, Trajectory};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Torque components per joint over time: `[joint][sample]`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Components {
    pub torque: Vec<Vec<f64>>,
    pub inertial: Vec<Vec<f64>>,
    pub coriolis: Vec<Vec<f64>>,
    pub gravity: Vec<Vec<f64>>,
}

impl Components {
    /// The per-joint series of row-major (samples, n) arrays.
    pub(super) fn from_rows(
        n: usize,
        torque: &[f64],
        inertial: &[f64],
        coriolis: &[f64],
        gravity: &[f64],
    ) -> Self {
        let split = |v: &[f64]| {
            (0..n)
                .map(|j| v.iter().skip(j).step_by(n).copied().collect())
                .collect()
        };
        Self {
            torque: split(torque),
            inertial: split(inertial),
            coriolis: split(coriolis),
            gravity: split(gravity),
        }
    }

    /// Torque, inertial, Coriolis or gravity (0-3).
    pub(super) fn get(&self, which: usize) -> &Vec<Vec<f64>> {
        [&self.torque, &self.inertial, &self.coriolis, &self.gravity][which]
    }
}

/// One held-out character: the dataset's ground truth and DeLaN's components.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CharacterSeries {
    pub label: String,
    /// Time stamps, s.
    pub t: Vec<f64>,
    pub truth: Components,
    pub delan: Components,
}

/// The `offline-validation` experiment: metrics and the component time series.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Validation {
    pub train: Vec<String>,
    pub test: Vec<String>,
    pub steps: usize,
    pub lr: f64,
    pub seed: u64,
    pub train_metrics: Metrics,
    pub test_metrics: Metrics,
    /// Per component (torque, inertial, Coriolis, gravity): test MSE divided by the variance
    /// of the true component over the test samples (0 is perfect, 1 is as good as a constant).
    pub normalised_mse: [f64; 4],
    pub characters: Vec<CharacterSeries>,
    pub train_seconds: f64,
}

fn samples_of(trajs: &[&Trajectory]) -> Result<Samples> {
    Ok(Samples::from_trajectories(trajs)?)
}

/// DeLaN trained offline on six random characters, evaluated on a, d and e.
pub fn validation(ctx: &Ctx) -> Result<Validation> {
    let seed = 0;
    let pool: Vec<String> = ctx
        .data
        .labels()
        .into_iter()
        .filter(|l| !OFFLINE_VALIDATION_TEST.contains(l))
        .map(String::from)
        .collect();
    let train_labels = choose(&pool, 6, seed);
    let get = |l: &str| {
        ctx.data
            .get(l)
            .with_context(|| format!("no character '{l}' in the dataset"))
    };
    let train_t: Vec<&Trajectory> = train_labels.iter().map(|l| get(l)).collect::<Result<_>>()?;
    let test_t: Vec<&Trajectory> = OFFLINE_VALIDATION_TEST
        .iter()
        .map(|l| get(l))
        .collect::<Result<_>>()?;
    let train = samples_of(&train_t)?;
    let test = samples_of(&test_t)?;
    // One run, so it can afford the longer training the component plots need. Everything
    // the run yields is computed inside it, so a shard can store it.
    let steps = 4 * ctx.profile.offline_steps;
    let out = ctx.par_map("training DeLaN", &[()], |_| {
        let (model, report) = train_offline(
            &ctx.catalog,
            &two_link_model(&ctx.catalog, &Row::Delan)?,
            &train,
            steps,
            OFFLINE_LR,
            LossKind::Mse,
            seed,
        )?;
        let train_metrics = evaluate(&model, &train)?;
        let test_metrics = evaluate(&model, &test)?;
        let n = test.n_dof;
        let mut characters = Vec::new();
        let mut normalised = [0.0; 4];
        let all = predict(&model, &test)?;
        let (tm, tc, tg) = test
            .truth
            .as_ref()
            .context("the dataset has no ground-truth components")?;
        for (k, (pred, truth)) in [
            (&all.torque, &test.tau),
            (&all.inertial, tm),
            (&all.coriolis, tc),
            (&all.gravity, tg),
        ]
        .into_iter()
        .enumerate()
        {
            let mse = delan_core::train::metrics::mse(pred, truth, n);
            // mse sums over joints (the public code's definition), so the variances are
            // summed.
            let var = column_variance(truth, n).iter().sum::<f64>();
            normalised[k] = mse / var;
        }
        for t in &test_t {
            let s = samples_of(&[*t])?;
            let p = predict(&model, &s)?;
            let (m, c, g) = s.truth.as_ref().context("ground truth")?;
            let time =
                t.t.clone()
                    .unwrap_or_else(|| (0..t.len()).map(|i| i as f64 / 25.0).collect());
            characters.push(CharacterSeries {
                label: t.label.clone(),
                t: time,
                truth: Components::from_rows(n, &s.tau, m, c, g),
                delan: Components::from_rows(n, &p.torque, &p.inertial, &p.coriolis, &p.gravity),
            });
        }
        Ok(Validation {
            train: train_labels.clone(),
            test: OFFLINE_VALIDATION_TEST.map(String::from).to_vec(),
            steps: report.steps,
            lr: OFFLINE_LR,
            seed,
            train_metrics,
            test_metrics,
            normalised_mse: normalised,
            characters,
            train_seconds: report.train_seconds,
        })
    })?;
    Ok(out.into_iter().next().expect("one run"))
}

const COMPONENTS: [(&str, &str); 4] = [
    ("torque tau", "tau"),
    ("inertial force H qdd", "H qdd"),
    ("Coriolis and centripetal c", "c"),
    ("gravity g", "g"),
];

/// Fig. 4.2 a-d: true and learned tau, H qdd, c and g over the test characters.
pub fn plot_validation(v: &Validation, path: &Path) -> Result<()> {
    let n = v.characters.first().map_or(0, |c| c.truth.torque.len());
    let mut panels = Vec::new();
    for (k, (name, short)) in COMPONENTS.iter().enumerate() {
        for j in 0..n {
            let mut truth = Vec::new();
            let mut learned = Vec::new();
            let mut marks = Vec::new();
            let mut offset = 0.0;
            for c in &v.characters {
                let t0 = c.t.first().copied().unwrap_or(0.0);
                marks.push((offset, format!(" '{}'", c.label)));
                for (i, t) in c.t.iter().enumerate() {
                    truth.push((offset + t - t0, c.truth.get(k)[j][i]));
                    learned.push((offset + t - t0, c.delan.get(k)[j][i]));
                }
                offset += c.t.last().copied().unwrap_or(0.0) - t0 + 0.2;
            }
            panels.push(Panel {
                title: format!("{name}, joint {}", j + 1),
                x_label: "time, s (characters a, d, e in sequence)".into(),
                y_label: format!("{short}, N m"),
                series: vec![
                    Series::line("ground truth", colors::TRUTH, truth),
                    Series::line("DeLaN", colors::DELAN, learned),
                ],
                marks,
                ..Panel::default()
            });
        }
    }
    plot::line_figure(
        path,
        &format!(
            "Offline DeLaN on six characters ({}), tested on a, d, e (thesis fig. 4.2 a-d)",
            v.train.join(", ")
        ),
        &panels,
        n.max(1),
        (760, 330),
    )
}

/// The disambiguation claim: each component's MSE / variance below
/// `validation_normalised_mse_max`.
pub fn claims_validation(v: &Validation, cr: &Criteria) -> Vec<Claim> {
    let max = cr.validation_normalised_mse_max;
    let nm = v.normalised_mse;
    let names = ["tau", "H qdd", "c", "g"];
    let detail = names
        .iter()
        .zip(nm)
        .map(|(n, x)| format!("{n} {x:.3}"))
        .collect::<Vec<_>>()
        .join(", ");
    vec![
        Claim::new(
            "offline-validation",
            "DeLaN trained only on the superimposed torque disambiguates H qdd, c and g: all components match the ground truth closely on unseen characters (4.2.1)",
            format!(
                "test MSE / variance of the true component: {detail} (held if every one is below {max}); test torque MSE {:.2e}",
                v.test_metrics.torque_mse
            ),
            nm.iter().all(|x| *x < max),
        ),
    ]
}

/// One offline run of the sample-size experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SizeRun {
    pub model: String,
    pub n: usize,
    pub seed: u64,
    pub train: Vec<String>,
    pub test_mse: f64,
    pub test_mse_per_joint: Vec<f64>,
    pub train_mse: f64,
    pub train_seconds: f64,
}

/// The `offline-sample-size` experiment: every (model, n, seed) run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SampleSize {
    /// The rows: `delan` (the thesis' architecture), `delan-<prior>` rows, `ffnn`.
    #[serde(default = "first_edition_models")]
    pub models: Vec<String>,
    pub sizes: Vec<usize>,
    pub seeds: usize,
    pub steps: usize,
    pub lr: f64,
    pub runs: Vec<SizeRun>,
}

fn first_edition_models() -> Vec<String> {
    [Row::Delan, Row::Ffnn].map(|r| r.to_string()).to_vec()
}

/// DeLaN and the FF-NN trained on n random characters each, tested on the remaining ones.
pub fn sample_size(ctx: &Ctx) -> Result<SampleSize> {
    let p = &ctx.profile;
    let models: Vec<Row> = delan_rows(p).into_iter().chain([Row::Ffnn]).collect();
    let labels: Vec<String> = ctx.data.labels().into_iter().map(String::from).collect();
    let mut jobs = Vec::new();
    for &n in &p.sample_sizes {
        anyhow::ensure!(
            (1..labels.len()).contains(&n),
            "training set size {n} leaves no test character"
        );
        for seed in 0..p.seeds as u64 {
            for model in &models {
                jobs.push((model.clone(), n, seed));
            }
        }
    }
    let steps = p.offline_steps;
    let runs = ctx.par_map(
        "DeLaN and FF-NN over training set sizes",
        &jobs,
        |(model, n, seed)| {
            let (n, seed) = (*n, *seed);
            let train_labels = choose(&labels, n, seed);
            let (tr, te): (Vec<&Trajectory>, Vec<&Trajectory>) = ctx
                .data
                .trajectories
                .iter()
                .partition(|t| train_labels.contains(&t.label));
            let train = samples_of(&tr)?;
            let test = samples_of(&te)?;
            let (m, report) = train_offline(
                &ctx.catalog,
                &two_link_model(&ctx.catalog, model)?,
                &train,
                steps,
                OFFLINE_LR,
                LossKind::Mse,
                seed,
            )?;
            let tm = evaluate(&m, &test)?;
            Ok(SizeRun {
                model: model.to_string(),
                n,
                seed,
                train: train_labels,
                test_mse: tm.torque_mse,
                test_mse_per_joint: tm.torque_mse_per_joint.clone(),
                train_mse: evaluate(&m, &train)?.torque_mse,
                train_seconds: report.train_seconds,
            })
        },
    )?;
    Ok(SampleSize {
        models: models.iter().map(Row::to_string).collect(),
        sizes: p.sample_sizes.clone(),
        seeds: p.seeds,
        steps,
        lr: OFFLINE_LR,
        runs,
    })
}

/// Per size: (median, 5th, 95th percentile) of `value` over the runs of `model`.
fn over_seeds(
    s: &SampleSize,
    model: &str,
    value: impl Fn(&SizeRun) -> f64,
) -> Vec<(f64, f64, f64, f64)> {
    s.sizes
        .iter()
        .map(|&n| {
            let v: Vec<f64> = s
                .runs
                .iter()
                .filter(|r| r.model == model && r.n == n)
                .map(&value)
                .collect();
            band_point(n as f64, &v)
        })
        .collect()
}

/// Fig. 4.2 e: test MSE per joint over n, median and 5-95 % over seeds.
pub fn plot_sample_size(s: &SampleSize, path: &Path) -> Result<()> {
    let n_dof = s.runs.first().map_or(2, |r| r.test_mse_per_joint.len());
    let mut panels = Vec::new();
    for j in 0..=n_dof {
        let pick = move |r: &SizeRun| {
            if j < n_dof {
                r.test_mse_per_joint[j]
            } else {
                r.test_mse
            }
        };
        let series = s
            .models
            .iter()
            .map(|m| {
                let st = over_seeds(s, m, pick);
                Series::line(
                    format!(
                        "{} (median over {} seeds, 5-95 %)",
                        plot::model_label(m),
                        s.seeds
                    ),
                    colors::model(m),
                    st.iter().map(|x| (x.0, x.1)).collect(),
                )
                .with_markers()
                .with_band(st.iter().map(|x| (x.0, x.2, x.3)).collect())
            })
            .collect();
        panels.push(Panel {
            title: if j < n_dof {
                format!("joint {}", j + 1)
            } else {
                "all joints".into()
            },
            x_label: "training characters n".into(),
            y_label: "test torque MSE, (N m)^2".into(),
            log_y: true,
            series,
            ..Panel::default()
        });
    }
    plot::line_figure(
        path,
        &format!(
            "Offline test MSE on the held-out characters, {} steps per run (thesis fig. 4.2 e)",
            s.steps
        ),
        &panels,
        n_dof + 1,
        (620, 460),
    )
}

/// Test MSE of `model`'s runs at the `i`th size, one value per seed in seed order (NaN for a
/// seed without a run), so the bootstrap can pair rows by seed.
fn per_seed(s: &SampleSize, model: &Row, i: usize) -> Vec<f64> {
    by_seed(s.seeds, |seed| {
        s.runs
            .iter()
            .find(|r| r.model == *model && r.n == s.sizes[i] && r.seed == seed)
            .map(|r| r.test_mse)
    })
}

/// Both halves of fig. 4.2 e, each a statistic with its paired seed interval: FF-NN /
/// DeLaN median test MSE above 1 at every n <= `sample_size_small_max`; and the gap, that
/// ratio at the smallest size over the ratio at the largest, above
/// `sample_size_gap_growth_min` (with the smallest size's ratio above 1).
pub fn claims_sample_size(s: &SampleSize, cr: &Criteria) -> Vec<Claim> {
    let d: Vec<Vec<f64>> = (0..s.sizes.len())
        .map(|i| per_seed(s, &Row::Delan, i))
        .collect();
    let f: Vec<Vec<f64>> = (0..s.sizes.len())
        .map(|i| per_seed(s, &Row::Ffnn, i))
        .collect();
    // The gap as a ratio: MSEs span decades over n, so a difference would grow with the
    // errors themselves whatever the models did.
    let ratio_at = |i: usize, pick: &[usize]| median_at(&f[i], pick) / median_at(&d[i], pick);
    let ratio = |i: usize| ratio_at(i, &(0..s.seeds).collect::<Vec<_>>());
    let ratio_test = |i: usize| {
        Test::new(
            format!("FF-NN / DeLaN median test MSE at n={}", s.sizes[i]),
            paired_bootstrap(s.seeds, |pick| ratio_at(i, pick)),
            Criterion::Above(1.0),
        )
    };
    let small_max = cr.sample_size_small_max;
    let small: Vec<usize> = (0..s.sizes.len())
        .filter(|&i| s.sizes[i] <= small_max)
        .collect();
    let detail = small
        .iter()
        .map(|&i| {
            format!(
                "n={}: DeLaN {:.2e} vs FF-NN {:.2e}",
                s.sizes[i],
                median(&d[i]),
                median(&f[i])
            )
        })
        .collect::<Vec<_>>()
        .join("; ");
    let all = (0..s.sizes.len()).filter(|&i| ratio(i) > 1.0).count();
    let by_size = |pick: fn(usize, usize) -> bool| {
        (0..s.sizes.len()).reduce(|a, b| if pick(s.sizes[b], s.sizes[a]) { b } else { a })
    };
    let (lo, hi) = (by_size(|a, b| a < b), by_size(|a, b| a > b));
    let min_growth = cr.sample_size_gap_growth_min;
    let gap_claim = "The gap between DeLaN and the FF-NN grows as the training set shrinks (4.2.1: \"the difference in performance increases when the training set is reduced\")";
    let gap = match (lo, hi) {
        (Some(lo), Some(hi)) if s.sizes[lo] < s.sizes[hi] => {
            // The trend over every size, not the two end points: the fitted ratio at the
            // smallest size over the fitted ratio at the largest.
            let n: Vec<f64> = s.sizes.iter().map(|&n| n as f64).collect();
            let growth = Test::new(
                format!(
                    "fitted ratio at n={} over fitted ratio at n={} (log-log line over {} sizes)",
                    s.sizes[lo],
                    s.sizes[hi],
                    s.sizes.len()
                ),
                paired_bootstrap(s.seeds, |pick| {
                    let r: Vec<f64> = (0..s.sizes.len()).map(|i| ratio_at(i, pick)).collect();
                    1.0 / fitted_growth(&n, &r)
                }),
                Criterion::Above(min_growth),
            );
            Claim::judged(
                "offline-sample-size",
                gap_claim,
                format!(
                    "FF-NN / DeLaN median test MSE: {:.2}x at n={}, {:.2}x at n={}; per size {} (held if DeLaN is ahead at the smallest size, a ratio above 1, and the first ratio over the second exceeds {min_growth})",
                    ratio(lo),
                    s.sizes[lo],
                    ratio(hi),
                    s.sizes[hi],
                    (0..s.sizes.len())
                        .map(|i| format!("n={}: {:.2}x", s.sizes[i], ratio(i)))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                // A gap that grows in the FF-NN's favour is not the thesis' gap.
                vec![ratio_test(lo), growth],
            )
        }
        _ => Claim::new(
            "offline-sample-size",
            gap_claim,
            "one training set size: no gap to compare (held if it grows from the largest to the smallest size)".into(),
            false,
        ),
    };
    let below = format!(
        "median test torque MSE over {} seeds, {detail} (held if DeLaN is lower at every n <= {small_max}); DeLaN lower at {all} of {} sizes overall",
        s.seeds,
        s.sizes.len()
    );
    let below_claim =
        "DeLaN's offline test MSE is below the FF-NN's for small training sets (fig. 4.2 e)";
    vec![
        Claim::judged(
            "offline-sample-size",
            below_claim,
            below,
            small.iter().map(|&i| ratio_test(i)).collect(),
        ),
        gap,
    ]
}

#[cfg(test)]
mod tests {
    use super::super::report::Verdict;
    use super::*;

    fn criteria() -> Criteria {
        super::super::Profile::named("quick").unwrap().criteria
    }

    /// A sample-size result whose runs have these test MSEs (DeLaN, FF-NN) per size, the
    /// same for each of 3 seeds.
    fn sizes(points: &[(usize, f64, f64)]) -> SampleSize {
        let runs = points
            .iter()
            .flat_map(|&(n, d, f)| {
                (0..3).flat_map(move |seed| {
                    [(Row::Delan, d), (Row::Ffnn, f)].map(|(model, e)| SizeRun {
                        model: model.to_string(),
                        n,
                        seed,
                        train: vec![],
                        // Seeds spread around the median, which is `e`.
                        test_mse: e * [0.5, 1.0, 4.0][seed as usize],
                        test_mse_per_joint: vec![e, e],
                        train_mse: e,
                        train_seconds: 0.0,
                    })
                })
            })
            .collect();
        SampleSize {
            models: first_edition_models(),
            sizes: points.iter().map(|p| p.0).collect(),
            seeds: 3,
            steps: 1,
            lr: 1e-3,
            runs,
        }
    }

    #[test]
    fn both_halves_of_fig_4_2_e() {
        let c = criteria();
        // DeLaN lower everywhere, the ratio 10x at n=1 shrinking to 2x at n=12: both hold.
        let good = claims_sample_size(&sizes(&[(1, 1.0, 10.0), (4, 0.5, 2.0), (12, 0.1, 0.2)]), &c);
        assert!(good.iter().all(|c| c.held), "{good:?}");
        assert!(
            good[1].measured.contains("10.00x at n=1, 2.00x at n=12"),
            "{}",
            good[1].measured
        );
        // DeLaN lower, but the gap widens with more data: only the first half holds.
        let widening =
            claims_sample_size(&sizes(&[(1, 1.0, 2.0), (4, 0.5, 2.0), (12, 0.1, 1.0)]), &c);
        assert!(widening[0].held && !widening[1].held, "{widening:?}");
        // The FF-NN lower at n=4 (a small size): the first half fails, whatever the gap.
        let lost = claims_sample_size(&sizes(&[(1, 1.0, 10.0), (4, 0.5, 0.4), (12, 0.1, 0.2)]), &c);
        assert!(!lost[0].held && lost[1].held, "{lost:?}");
        // One size: no gap to judge.
        // DeLaN behind everywhere, the FF-NN's lead shrinking with less data: the ratio
        // grows, but not in DeLaN's favour.
        let behind = claims_sample_size(&sizes(&[(1, 1.0, 0.9), (12, 0.1, 0.05)]), &c);
        assert!(!behind[0].held && !behind[1].held, "{behind:?}");
        let one = claims_sample_size(&sizes(&[(2, 1.0, 10.0)]), &c);
        assert!(one[0].held && !one[1].held);
        // The criterion is read from the profile: a growth of 4x is not more than 5, though
        // more than quick's 1 (not an exact tie: the fitted line is exact only to rounding).
        let strict = Criteria {
            sample_size_gap_growth_min: 5.0,
            ..c.clone()
        };
        let four = sizes(&[(1, 1.0, 10.0), (12, 0.1, 0.25)]);
        assert!(claims_sample_size(&four, &c)[1].held);
        let g = claims_sample_size(&four, &strict);
        assert!(
            !g[1].held && g[1].measured.contains("exceeds 5"),
            "{}",
            g[1].measured
        );
        let loose = Criteria {
            sample_size_small_max: 0,
            ..c
        };
        assert!(!claims_sample_size(&sizes(&[(1, 1.0, 10.0)]), &loose)[0].held);
    }

    #[test]
    fn seeds_that_disagree_read_inconclusive() {
        // At n=1 the FF-NN is 4x worse on two seeds and 4x better on one: the median ratio
        // is above 1, but a resample of the seeds can put it below, so the seeds cannot
        // tell; at n=12 every seed agrees (a point interval).
        let mut s = sizes(&[(1, 1.0, 1.0), (12, 0.1, 0.2)]);
        for r in s.runs.iter_mut().filter(|r| r.n == 1) {
            r.test_mse = match (Row::named(&r.model), r.seed) {
                (Row::Delan, _) => 1.0,
                (_, 0) => 0.25,
                _ => 4.0,
            };
        }
        let c = claims_sample_size(&s, &criteria());
        assert_eq!(c[0].verdict(), Verdict::Inconclusive, "{:?}", c[0].tests);
        assert!(!c[0].held);
        let t = &c[0].tests[0];
        assert_eq!(
            (t.interval.estimate, t.interval.low, t.interval.high),
            (4.0, 0.25, 4.0)
        );
        // n=12 is above the quick profile's small sizes: one test.
        assert_eq!(c[0].tests.len(), 1);
        // The gap claim needs the smallest size's ratio above 1: inconclusive as well.
        assert_eq!(c[1].verdict(), Verdict::Inconclusive, "{:?}", c[1].tests);
    }

    #[test]
    fn the_validation_threshold_comes_from_the_profile() {
        let metrics = || -> Metrics {
            serde_json::from_value(serde_json::json!({
                "samples": 1, "torque_mse": 0.0, "torque_mse_per_joint": [0.0], "power_mse": 0.0
            }))
            .unwrap()
        };
        let v = |nm: [f64; 4]| Validation {
            train: vec![],
            test: vec![],
            steps: 1,
            lr: 1e-3,
            seed: 0,
            train_metrics: metrics(),
            test_metrics: metrics(),
            normalised_mse: nm,
            characters: vec![],
            train_seconds: 0.0,
        };
        let c = criteria();
        assert!(claims_validation(&v([0.01, 0.02, 0.05, 0.09]), &c)[0].held);
        assert!(!claims_validation(&v([0.01, 0.02, 0.11, 0.09]), &c)[0].held);
        let loose = Criteria {
            validation_normalised_mse_max: 0.2,
            ..c
        };
        let cl = claims_validation(&v([0.01, 0.02, 0.11, 0.09]), &loose);
        assert!(
            cl[0].held && cl[0].measured.contains("below 0.2"),
            "{}",
            cl[0].measured
        );
    }
}
