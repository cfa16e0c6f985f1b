//! The tasks' data, split so that tuning cannot reach a test trajectory: [`FitData`] (the
//! training and validation trajectories, the only thing a row is trained or tuned on) and
//! [`TestData`] (the scored sets) are separate values, and a `FitData` refuses any
//! trajectory named in the task's test set.
use super::profile::{CharacterTask, CosineTask};
use crate::reproduce::common::choose as seeding_choose;
use anyhow::{bail, Context, Result};
use delan_control::config::{PLANT_INERTIA_STREAM, PLANT_NOISE_STREAM};
use delan_control::robots::{CosineCentre, CosineFamily, Robot};
use delan_control::Catalog;
use delan_core::{Samples, Trajectory, TrajectoryDataset};
use delan_sim::{Friction, Model};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// What a row is trained and tuned on: validation trajectories first, then training ones.
/// It holds no test trajectory (construction refuses one) and has no way to reach one.
///
/// This is what makes a tuning on test data unbuildable; the tuner's only input is this
/// type, which has no test set:
///
/// ```compile_fail
/// fn tune_on_test(fit: &delan_bench::benchmark::FitData) -> usize {
///     fit.test.len() // no such field: the test trajectories live in `TestData` only
/// }
/// ```
#[derive(Clone, Debug)]
pub struct FitData {
    dataset: TrajectoryDataset,
    validation: usize,
}

impl FitData {
    /// A split of `validation` and `train` trajectories; an error names any trajectory that
    /// is also in `test` (by label), or a label used twice.
    pub fn new(
        validation: Vec<Trajectory>,
        train: Vec<Trajectory>,
        test: &[String],
    ) -> Result<Self> {
        if validation.is_empty() || train.is_empty() {
            bail!("a task needs training and validation trajectories");
        }
        if let Some(t) = validation
            .iter()
            .chain(&train)
            .find(|t| test.contains(&t.label))
        {
            bail!(
                "trajectory '{}' is a test trajectory of this task: it cannot be trained or \
                 tuned on",
                t.label
            );
        }
        let count = validation.len();
        let mut all = validation;
        all.extend(train);
        Ok(Self {
            dataset: TrajectoryDataset::new(all)?,
            validation: count,
        })
    }

    /// Every trajectory, the validation ones first.
    pub fn dataset(&self) -> &TrajectoryDataset {
        &self.dataset
    }

    /// How many of the first trajectories are validation ones.
    pub fn validation_count(&self) -> usize {
        self.validation
    }

    /// The validation samples.
    pub fn validation(&self) -> Result<Samples> {
        let v: Vec<&Trajectory> = self.dataset.trajectories[..self.validation]
            .iter()
            .collect();
        Ok(Samples::from_trajectories(&v)?)
    }

    /// Labels of the training trajectories.
    pub fn train_labels(&self) -> Vec<String> {
        self.dataset.trajectories[self.validation..]
            .iter()
            .map(|t| t.label.clone())
            .collect()
    }
}

/// One scored set of a task: its name in the scorecard (`1x`, `2x`, ... for cosine scales,
/// `test` otherwise) and samples.
#[derive(Clone, Debug)]
pub struct TestSet {
    pub name: String,
    pub samples: Samples,
    /// Initial states of the passive rollouts scored on this set (q, qd), if any.
    pub rollout_starts: Vec<(Vec<f64>, Vec<f64>)>,
}

/// The scored sets of a task, built apart from its [`FitData`].
#[derive(Clone, Debug)]
pub struct TestData {
    pub sets: Vec<TestSet>,
}

/// The training characters of seed `seed` at set size `n`: drawn without replacement from
/// the characters that are neither validation nor test.
pub fn character_fit(
    data: &TrajectoryDataset,
    task: &CharacterTask,
    n: usize,
    seed: u64,
) -> Result<FitData> {
    let held: Vec<&String> = task.validation.iter().chain(&task.test).collect();
    let pool: Vec<String> = data
        .labels()
        .into_iter()
        .filter(|l| !held.iter().any(|h| h == l))
        .map(String::from)
        .collect();
    if pool.len() < n {
        bail!(
            "characters: {n} training characters asked for, {} are neither validation nor test",
            pool.len()
        );
    }
    let get = |l: &String| {
        data.get(l)
            .cloned()
            .with_context(|| format!("characters: no character '{l}' in the dataset"))
    };
    let train = seeding_choose(&pool, n, seed)
        .iter()
        .map(get)
        .collect::<Result<_>>()?;
    let validation = task.validation.iter().map(get).collect::<Result<_>>()?;
    FitData::new(validation, train, &task.test)
}

/// The test characters.
pub fn character_test(data: &TrajectoryDataset, task: &CharacterTask) -> Result<TestData> {
    let t: Vec<&Trajectory> = task
        .test
        .iter()
        .map(|l| {
            data.get(l)
                .with_context(|| format!("characters: no character '{l}' in the dataset"))
        })
        .collect::<Result<_>>()?;
    Ok(TestData {
        sets: vec![TestSet {
            name: "test".into(),
            samples: Samples::from_trajectories(&t)?,
            rollout_starts: Vec::new(),
        }],
    })
}

/// The plant of a cosine task: its rigid-body model (inertias perturbed as the preset says,
/// from the task's data seed) and its friction.
pub struct CosinePlant<'a> {
    pub robot: &'a Robot,
    /// The robot's nominal model (its joint limits centre the cosines).
    pub nominal: Model,
    pub model: Model,
    pub friction: Option<Friction>,
}

impl<'a> CosinePlant<'a> {
    pub fn new(catalog: &'a Catalog, task: &CosineTask) -> Result<Self> {
        let robot = catalog.robot(&task.robot)?;
        let nominal = robot.model()?;
        let preset = super::profile::plant_preset(robot, &task.plant)?;
        let model = robot.perturbed_model(
            preset.inertia_perturbation,
            task.data_seed,
            PLANT_INERTIA_STREAM,
        )?;
        let friction = preset
            .friction
            .map(|f| f.simulator(&(0..model.nv()).collect::<Vec<_>>()));
        Ok(Self {
            robot,
            nominal,
            model,
            friction,
        })
    }

    /// Trajectory `name` of `task` at velocity scale `scale`: the exact cosine sampled every
    /// `dt`, the plant's torque `M qdd + c + g + tau_f` along it, ground truth (M qdd, c, g)
    /// of the plant's rigid body, and the measured q, qd, qdd with the task's noise (seeded
    /// by the data seed, the trajectory and the scale).
    pub fn trajectory(&self, task: &CosineTask, name: &str, scale: f64) -> Result<Trajectory> {
        let w = task
            .frequencies
            .get(name)
            .with_context(|| format!("no trajectory '{name}'"))?;
        let family = CosineFamily {
            centre: CosineCentre::Limits {
                divisor: task.divisor,
            },
            frequencies: vec![(name.to_string(), w.clone())],
        };
        let spec = family.spec(
            name,
            task.beta * scale,
            &self.nominal.lower_limits(),
            &self.nominal.upper_limits(),
        )?;
        let label = if scale == 1.0 {
            name.to_string()
        } else {
            format!("{name}@{scale}")
        };
        let mut tr = spec.plant_trajectory(
            &self.model,
            self.friction.as_ref(),
            task.duration,
            task.dt,
            label,
        )?;
        if let Some(s) = &task.noise {
            let mut rng = ChaCha8Rng::seed_from_u64(task.data_seed);
            // One stream per (trajectory, scale): the same draws whatever else the task holds.
            rng.set_stream(PLANT_NOISE_STREAM ^ stream_of(name, scale));
            for (v, std) in [
                (&mut tr.q, s.q_std),
                (&mut tr.qd, s.qd_std),
                (&mut tr.qdd, s.qdd_std),
            ] {
                for x in v.iter_mut() {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    *x += std * z;
                }
            }
        }
        Ok(tr)
    }

    /// The task's split: validation and training trajectories at scale 1.
    pub fn fit(&self, task: &CosineTask) -> Result<FitData> {
        let make = |names: &[String]| -> Result<Vec<Trajectory>> {
            names
                .iter()
                .map(|n| self.trajectory(task, n, 1.0))
                .collect()
        };
        FitData::new(make(&task.validation)?, make(&task.train)?, &task.test)
    }

    /// The test trajectories at every scale of the task, one set per scale; the first
    /// scale's set carries the passive-rollout starts (evenly spaced test states).
    pub fn test(&self, task: &CosineTask) -> Result<TestData> {
        let mut sets = Vec::new();
        for (k, &scale) in task.scales.iter().enumerate() {
            let t: Vec<Trajectory> = task
                .test
                .iter()
                .map(|n| self.trajectory(task, n, scale))
                .collect::<Result<_>>()?;
            let refs: Vec<&Trajectory> = t.iter().collect();
            let samples = Samples::from_trajectories(&refs)?;
            let rollout_starts = if k == 0 && task.rollouts > 0 {
                let n = samples.n_dof;
                let stride = (samples.len() / task.rollouts).max(1);
                (0..task.rollouts)
                    .map(|r| (r * stride).min(samples.len() - 1))
                    .map(|i| {
                        (
                            samples.q[i * n..(i + 1) * n].to_vec(),
                            samples.qd[i * n..(i + 1) * n].to_vec(),
                        )
                    })
                    .collect()
            } else {
                Vec::new()
            };
            sets.push(TestSet {
                name: format!("{scale}x"),
                samples,
                rollout_starts,
            });
        }
        Ok(TestData { sets })
    }
}

/// A stream number of (trajectory name, scale), FNV-1a of both.
fn stream_of(name: &str, scale: f64) -> u64 {
    name.bytes()
        .chain(scale.to_bits().to_le_bytes())
        .fold(0xcbf2_9ce4_8422_2325, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::benchmark::profile::BenchProfile;
    use delan_sim::{nonlinear_effects, rnea, Data};

    fn profile() -> BenchProfile {
        BenchProfile::load("bench-test").unwrap().profile
    }

    #[test]
    fn a_test_trajectory_cannot_enter_the_fit_data() {
        let catalog = Catalog::builtin();
        let p = profile();
        let t = &p.cosines["panda"];
        let plant = CosinePlant::new(&catalog, t).unwrap();
        let tr = |n: &str| plant.trajectory(t, n, 1.0).unwrap();
        let e = FitData::new(vec![tr("c1")], vec![tr("c0"), tr("c2")], &t.test).unwrap_err();
        assert!(
            format!("{e:#}").contains("'c2' is a test trajectory"),
            "{e:#}"
        );
        let fit = plant.fit(t).unwrap();
        assert_eq!(fit.validation_count(), 1);
        assert_eq!(fit.train_labels(), ["c0"]);
        assert!(fit.dataset().get("c2").is_none());
    }

    #[test]
    fn character_draws_avoid_validation_and_test_and_vary_with_the_seed() {
        let data = TrajectoryDataset::load_npz(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../data/character_data.npz"
        ))
        .unwrap();
        let mut c = profile().characters;
        c.validation = vec!["b".into(), "m".into()];
        c.test = vec!["e".into(), "q".into(), "v".into()];
        let draws: Vec<Vec<String>> = (0..6)
            .map(|s| character_fit(&data, &c, 12, s).unwrap().train_labels())
            .collect();
        for d in &draws {
            assert_eq!(d.len(), 12);
            assert!(d
                .iter()
                .all(|l| !["b", "m", "e", "q", "v"].contains(&l.as_str())));
        }
        assert!(
            draws.windows(2).any(|w| w[0] != w[1]),
            "the draw depends on the seed"
        );
        let e = character_fit(&data, &c, 16, 0).unwrap_err();
        assert!(format!("{e:#}").contains("15 are neither"), "{e:#}");
    }

    /// The generated torques against an independent path: CRBA's M(q) times qdd plus the
    /// nonlinear effects, plus the preset's friction; and qd against finite differences of
    /// q (the analytic derivatives are the data's, not a numerical estimate).
    #[test]
    fn cosine_torques_are_the_plants_inverse_dynamics() {
        let catalog = Catalog::builtin();
        let p = profile();
        let mut t = p.cosines["wam"].clone();
        t.noise = None;
        let plant = CosinePlant::new(&catalog, &t).unwrap();
        assert!(plant.friction.is_some());
        let nominal = catalog.robot("wam7").unwrap().model().unwrap();
        let tr = plant.trajectory(&t, "c0", 2.0).unwrap();
        assert_eq!(tr.label, "c0@2");
        let n = tr.n_dof;
        let mut data = Data::new(&plant.model);
        let mut nominal_data = Data::new(&nominal);
        let mut differs = 0.0f64;
        for i in 1..tr.len() - 1 {
            let r = i * n..(i + 1) * n;
            let (q, qd, qdd) = (&tr.q[r.clone()], &tr.qd[r.clone()], &tr.qdd[r.clone()]);
            let m = delan_sim::crba(&plant.model, &mut data, q).clone();
            let nle = nonlinear_effects(&plant.model, &mut data, q, qd).clone();
            let f = plant.friction.as_ref().unwrap().torque(qd);
            let truth = tr.truth.as_ref().unwrap();
            for j in 0..n {
                let mqdd: f64 = (0..n).map(|k| m[(j, k)] * qdd[k]).sum();
                let want = mqdd + nle[j] + f[j];
                assert!((tr.tau[i * n + j] - want).abs() <= 1e-9 * (1.0 + want.abs()));
                assert!((truth.m[i * n + j] - mqdd).abs() <= 1e-9 * (1.0 + mqdd.abs()));
                let fd = (tr.q[(i + 1) * n + j] - tr.q[(i - 1) * n + j]) / (2.0 * t.dt);
                assert!(
                    (fd - qd[j]).abs() <= 0.05 * (1.0 + qd[j].abs()),
                    "{fd} {}",
                    qd[j]
                );
            }
            // The plant's inertias are the perturbed ones: its torque is not the URDF's.
            let nom = rnea(&nominal, &mut nominal_data, q, qd, qdd).clone();
            differs = differs.max(
                (0..n)
                    .map(|j| (nom[j] + f[j] - tr.tau[i * n + j]).abs())
                    .fold(0.0, f64::max),
            );
        }
        assert!(
            differs > 1e-3,
            "10 % inertia error changes the torque ({differs})"
        );
        // The noise is seeded: the same draw twice, another for another scale.
        let noisy = CosinePlant::new(&catalog, &p.cosines["wam"]).unwrap();
        let a = noisy.trajectory(&p.cosines["wam"], "c0", 1.0).unwrap();
        let b = noisy.trajectory(&p.cosines["wam"], "c0", 1.0).unwrap();
        assert_eq!(a.q, b.q);
        let clean = plant.trajectory(&t, "c0", 1.0).unwrap();
        let dq: Vec<f64> = a.q.iter().zip(&clean.q).map(|(x, y)| x - y).collect();
        let std = (dq.iter().map(|d| d * d).sum::<f64>() / dq.len() as f64).sqrt();
        assert!((std - 0.001).abs() < 0.0002, "q noise std {std}");
        assert_eq!(a.tau, clean.tau, "torques are exact");
    }
}
