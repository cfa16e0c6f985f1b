//! What an [`OnlineConfig`] means against a catalog: its robot, and the checks that refuse
//! a run no robot or learner could run before anything starts. Kept apart from the
//! configuration types, which robots and learners are built from, so those depend on
//! nothing here.
use super::*;

impl OnlineConfig {
    /// The robot of the run: [`OnlineConfig::robot_file`]'s, else the bundled `robot`
    /// of `catalog` ([`crate::Catalog::resolve_robot`]).
    pub fn resolve_robot<'a>(
        &self,
        catalog: &'a crate::Catalog,
    ) -> Result<Cow<'a, crate::robots::Robot>> {
        catalog.resolve_robot(&self.robot, self.robot_file.as_ref())
    }

    /// Rejects settings no run can use, before anything runs, with the rules `delan train`
    /// applies to the same quantities (learning rate finite and positive, weight decay finite
    /// and not negative, network width 1..=4096 and depth 1..=32, the mass-matrix rules), and:
    /// at least one iteration; no label twice, none both a training and a test trajectory;
    /// cosine names the robot has, with a velocity scale `@k` in [`COSINE_SCALE_RANGE`] and
    /// beta in (0, [`MAX_COSINE_BETA`]]; durations finite and at least two control steps;
    /// gains and plant matching the robot; a recording that does not overwrite the
    /// character dataset; and a run whose memory ([`OnlineConfig::memory_estimate`]) fits in
    /// [`MAX_RUN_MEMORY_BYTES`]. Messages name the field and the value.
    pub fn validate(&self, catalog: &crate::Catalog) -> Result<()> {
        self.validate_rates()?;
        if self.train.is_empty() && self.model.is_learned() {
            return config_err("a learned model needs training trajectories");
        }
        if self.train.is_empty() && self.test.is_empty() {
            return config_err("no trajectories to execute");
        }
        if self.iterations == 0 {
            return config_err("iterations must be at least 1, got 0");
        }
        delan_core::bounds::check_count(
            "iterations",
            self.iterations,
            1,
            delan_core::bounds::MAX_STEPS,
            "a budget of work",
        )?;
        self.validate_labels()?;
        if !(self.rne_perturbation.is_finite() && self.rne_perturbation >= 0.0) {
            return config_err(format!(
                "RNE perturbation must be finite and non-negative, got {}",
                self.rne_perturbation
            ));
        }
        self.validate_learner()?;
        let robot = self.resolve_robot(catalog)?;
        let n = robot.model()?.nv();
        self.validate_cosines(&robot)?;
        let l = &self.learner;
        l.validate_joints(n)?;
        if matches!(self.model, ModelKind::Delan | ModelKind::Ffnn) {
            let m = l.learned_joints(n).len();
            crate::online::NetworkLearner::model_config(self.model.clone(), m, l)?;
        }
        if let Some(g) = &self.gains {
            g.validate(n)?;
        }
        self.plant.validate(n)?;
        let c = &self.character;
        if !(c.still_fraction.is_finite() && (0.0..1.0).contains(&c.still_fraction)) {
            return config_err(format!(
                "character still fraction must be in [0, 1), got {}",
                c.still_fraction
            ));
        }
        self.validate_record()?;
        let m = self.memory_estimate(n)?;
        if m.total() > MAX_RUN_MEMORY_BYTES as f64 {
            return config_err(m.refusal(self));
        }
        Ok(())
    }

    /// Control and feed-forward rates: positive, the feed-forward at most the control rate.
    fn validate_rates(&self) -> Result<()> {
        if !(self.control_hz.is_finite() && self.control_hz > 0.0) {
            return config_err(format!(
                "control rate must be positive, got {}",
                self.control_hz
            ));
        }
        if !(self.feedforward_hz.is_finite()
            && self.feedforward_hz > 0.0
            && self.feedforward_hz <= self.control_hz)
        {
            return config_err(format!(
                "feed-forward rate must be positive and at most the control rate {}, got {}",
                self.control_hz, self.feedforward_hz
            ));
        }
        Ok(())
    }

    /// The learner's sizes, rates and training budget, and its prior's mass matrix.
    fn validate_learner(&self) -> Result<()> {
        let l = &self.learner;
        if l.training.batch_size == 0
            || l.network.width == 0
            || l.network.depth == 0
            || l.sample_stride == 0
        {
            return config_err(
                "learner width, depth, batch size and sample stride must be at least 1",
            );
        }
        if !(l.training.lr.is_finite() && l.training.lr > 0.0) {
            return config_err(format!(
                "learning rate must be positive, got {}",
                l.training.lr
            ));
        }
        if !(l.training.weight_decay.is_finite() && l.training.weight_decay >= 0.0) {
            return config_err(format!(
                "weight decay must be >= 0, got {}",
                l.training.weight_decay
            ));
        }
        // The counts a user types into the learner (flags, a robot profile's learner),
        // each under the bounds table's maximum (delan_core::bounds).
        use delan_core::bounds::{check_count, MAX_BATCH, MAX_STEPS};
        check_count(
            "batch",
            l.training.batch_size,
            1,
            MAX_BATCH,
            "more samples than any run holds",
        )?;
        check_count(
            "sample_stride",
            l.sample_stride,
            1,
            MAX_STEPS,
            "a count of control steps",
        )?;
        check_count(
            "epochs",
            l.epochs_per_trajectory,
            0,
            MAX_STEPS,
            "a budget of work",
        )?;
        if let Some(steps) = l.steps_per_trajectory {
            check_count(
                "steps_per_trajectory",
                steps,
                0,
                MAX_STEPS,
                "a budget of work",
            )?;
        }
        let no_training = match l.steps_per_trajectory {
            Some(steps) => steps == 0,
            None => l.epochs_per_trajectory == 0,
        };
        if self.clock == Clock::Lockstep && self.model.is_learned() && no_training {
            return config_err(
                "lockstep learning needs at least one epoch (or step) per trajectory",
            );
        }
        if let Some(m) = l.prior.mass() {
            m.validate()?;
        }
        Ok(())
    }

    /// Cosine labels name cosines the robot has.
    fn validate_cosines(&self, robot: &crate::robots::Robot) -> Result<()> {
        if self.trajectories == TrajectoryKind::Cosine {
            let names = robot.cosines()?.names();
            for l in self.train.iter().chain(&self.test) {
                let (name, _) = cosine_label(l)?;
                if !names.contains(&name) {
                    return config_err(format!(
                        "unknown cosine trajectory '{name}' in '{l}' (robot '{}' has {})",
                        robot.name,
                        names.join(", ")
                    ));
                }
            }
        }
        Ok(())
    }

    /// Labels: no duplicates, no overlap of training and test sets, cosines well formed.
    fn validate_labels(&self) -> Result<()> {
        for (set, labels) in [("training", &self.train), ("test", &self.test)] {
            let mut seen = std::collections::BTreeSet::new();
            for l in labels.iter() {
                if l.trim().is_empty() {
                    return config_err(format!("an empty {set} trajectory label"));
                }
                if !seen.insert(l.as_str()) {
                    return config_err(format!("{set} trajectory '{l}' is listed twice"));
                }
            }
        }
        if let Some(l) = self.test.iter().find(|l| self.train.contains(l)) {
            return config_err(format!(
                "trajectory '{l}' is both a training and a test trajectory: the test \
                 error would be measured on training data"
            ));
        }
        if self.trajectories == TrajectoryKind::Cosine {
            if !(self.cosine_beta.is_finite()
                && self.cosine_beta > 0.0
                && self.cosine_beta <= MAX_COSINE_BETA)
            {
                return config_err(format!(
                    "cosine beta must be in (0, {MAX_COSINE_BETA}], got {}",
                    self.cosine_beta
                ));
            }
            for l in self.train.iter().chain(&self.test) {
                cosine_label(l)?;
            }
        }
        Ok(())
    }

    /// A recording must not replace the dataset the run reads, nor a directory.
    fn validate_record(&self) -> Result<()> {
        let Some(rec) = &self.record else {
            return Ok(());
        };
        #[cfg(not(feature = "mcap"))]
        crate::mcap_log::available(rec)?;
        if rec.is_dir() {
            return config_err(format!(
                "recording {} is a directory, a file is expected",
                rec.display()
            ));
        }
        if self.trajectories == TrajectoryKind::Characters {
            let same = match (rec.canonicalize(), self.data.canonicalize()) {
                (Ok(a), Ok(b)) => a == b,
                _ => rec == &self.data,
            };
            if same {
                return config_err(format!(
                    "recording {} would overwrite the character dataset the run reads",
                    rec.display()
                ));
            }
        }
        Ok(())
    }

    /// Control steps of one executed trajectory (the reference grid: duration / dt + 1).
    fn steps_per_trajectory(&self) -> Result<f64> {
        let (what, d) = match self.trajectories {
            TrajectoryKind::Characters => ("character duration", self.character.duration),
            TrajectoryKind::Cosine => ("cosine duration", self.cosine_duration),
        };
        let dt = 1.0 / self.control_hz;
        if !(d.is_finite() && d >= 2.0 * dt) {
            return config_err(format!(
                "{what} must be finite and at least two control steps ({} s), got {d}",
                2.0 * dt
            ));
        }
        Ok((d / dt).round() + 1.0)
    }

    /// What a run of this configuration holds in memory at its peak, from the sizes alone
    /// (nothing is loaded or run); `n` is the robot's joint count. Everything that grows with
    /// the run's length is here: the references of every trajectory (3n f64 per step), the
    /// execution being run (8n f64, a model version and three latency samples per step),
    /// every training sample the trainer keeps (4n f64 and a shuffle index per sample,
    /// doubled for vector growth), the latency records of all steps (12 bytes per step)
    /// and one summary per execution. Recordings stream to disk per execution.
    pub fn memory_estimate(&self, n: usize) -> Result<MemoryEstimate> {
        let steps = self.steps_per_trajectory()?;
        let n = n as f64;
        let trajectories = (self.train.len() + self.test.len()) as f64;
        let passes = if self.model.is_learned() {
            self.iterations as f64
        } else {
            1.0
        };
        let executions = passes * self.train.len() as f64 + trajectories;
        let training_steps = if self.model.is_learned() {
            passes * self.train.len() as f64 * steps
        } else {
            0.0
        };
        let samples = (training_steps / self.learner.sample_stride.max(1) as f64).ceil();
        Ok(MemoryEstimate {
            steps_per_trajectory: steps,
            references: trajectories * steps * 24.0 * n,
            execution: steps * (64.0 * n + 20.0),
            training_samples: samples * 2.0 * (32.0 * n + 8.0),
            latency: executions * steps * 12.0,
            summaries: executions * 512.0,
        })
    }
}
