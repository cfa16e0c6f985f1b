//! Feed-forward models tau_ff = f^-1(q_d, qd_d, qdd_d): none (PD only), the analytical RNE
//! of the simulated robot (optionally with perturbed masses and inertias, a realistic
//! "engineered" model), and a learned model through the real-time predictor.
use crate::error::{Error, Result};
use crate::online::Snapshot;
use delan_sim::{Data, Model as SimModel};

/// An inverse-dynamics model the control loop can call at its feed-forward ticks. Calls must
/// not allocate or block.
pub trait FeedForward: Send {
    /// Writes f^-1(q, qd, qdd) into `tau`.
    fn inverse(&mut self, q: &[f64], qd: &[f64], qdd: &[f64], tau: &mut [f64]) -> Result<()>;
}

/// PD only: tau_ff = 0.
#[derive(Clone, Copy, Debug, Default)]
pub struct Zero;

impl FeedForward for Zero {
    fn inverse(&mut self, _: &[f64], _: &[f64], _: &[f64], tau: &mut [f64]) -> Result<()> {
        tau.fill(0.0);
        Ok(())
    }
}

/// The analytical model: tau_ff = RNEA(q, qd, qdd) of a rigid-body model.
pub struct Rne {
    model: SimModel,
    data: Data,
}

impl Rne {
    /// RNE of `model` as it is.
    pub fn new(model: SimModel) -> Self {
        let data = Data::new(&model);
        Self { model, data }
    }

    /// RNE of bundled robot `robot` (the `rne-residual` kind's nominal model) with every link mass and inertia entry scaled by its own
    /// factor (1 + sigma N(0, 1)), clamped to [0.2, 5] (an engineered model's parameter
    /// error); sigma = 0 is the simulated robot itself.
    pub fn perturbed(robot: &str, sigma: f64, seed: u64) -> Result<Self> {
        Ok(Self::new(
            crate::robots::bundled()
                .get(robot)?
                .perturbed_model(sigma, seed, 0)?,
        ))
    }

    /// The model evaluated.
    pub fn model(&self) -> &SimModel {
        &self.model
    }
}

impl FeedForward for Rne {
    fn inverse(&mut self, q: &[f64], qd: &[f64], qdd: &[f64], tau: &mut [f64]) -> Result<()> {
        let n = self.model.nv();
        if q.len() != n || qd.len() != n || qdd.len() != n || tau.len() != n {
            return Err(Error::FeedForward(format!("RNE expects {n} joints")));
        }
        let out = delan_sim::rnea(&self.model, &mut self.data, q, qd, qdd);
        tau.copy_from_slice(out.as_slice());
        Ok(())
    }
}

/// A learned model compiled for real time: the newest snapshot the loop has taken. Without
/// one (version 0) it answers zero torque: an untrained network's torques are arbitrary and
/// would throw the arm far off the path, spoiling the first samples (the thesis' loop
/// depends only on the PD controller at the start). The snapshot stays boxed so swapping
/// one in moves a pointer and frees nothing inside the loop.
#[derive(Clone, Debug, Default)]
pub struct Learned {
    pub snapshot: Option<Box<Snapshot>>,
    /// A model of some joints only (see [`crate::LearnerConfig::joints`]); `None`: all.
    pub select: Option<JointSelect>,
}

/// The joints a model of part of the robot sees, with buffers for their state so that the
/// gather and scatter around the model allocate nothing in the loop.
#[derive(Clone, Debug)]
pub struct JointSelect {
    joints: Vec<usize>,
    q: Vec<f64>,
    qd: Vec<f64>,
    qdd: Vec<f64>,
    tau: Vec<f64>,
}

impl JointSelect {
    /// A selection of `joints` (0-based, as [`crate::LearnerConfig::joints`]).
    pub fn new(joints: Vec<usize>) -> Self {
        let m = joints.len();
        Self {
            joints,
            q: vec![0.0; m],
            qd: vec![0.0; m],
            qdd: vec![0.0; m],
            tau: vec![0.0; m],
        }
    }

    /// The selected joints.
    pub fn joints(&self) -> &[usize] {
        &self.joints
    }

    /// Runs `model` on the selected joints of (q, qd, qdd); writes its torques to those
    /// joints of `tau` and zero to the others.
    fn call(
        &mut self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
        model: impl FnOnce(&[f64], &[f64], &[f64], &mut [f64]) -> Result<()>,
    ) -> Result<()> {
        for (k, &j) in self.joints.iter().enumerate() {
            self.q[k] = q[j];
            self.qd[k] = qd[j];
            self.qdd[k] = qdd[j];
        }
        model(&self.q, &self.qd, &self.qdd, &mut self.tau)?;
        tau.fill(0.0);
        for (k, &j) in self.joints.iter().enumerate() {
            tau[j] = self.tau[k];
        }
        Ok(())
    }
}

impl Learned {
    /// Published version in use (0: none yet).
    pub fn version(&self) -> u64 {
        self.snapshot.as_ref().map_or(0, |s| s.version)
    }
}

impl FeedForward for Learned {
    fn inverse(&mut self, q: &[f64], qd: &[f64], qdd: &[f64], tau: &mut [f64]) -> Result<()> {
        match (&mut self.snapshot, &mut self.select) {
            (Some(s), None) => Ok(s.predictor.inverse(q, qd, qdd, tau)?),
            (Some(s), Some(sel)) => sel.call(q, qd, qdd, tau, |q, qd, qdd, t| {
                Ok(s.predictor.inverse(q, qd, qdd, t)?)
            }),
            (None, _) => {
                tau.fill(0.0);
                Ok(())
            }
        }
    }
}

impl FeedForward for Box<dyn FeedForward> {
    fn inverse(&mut self, q: &[f64], qd: &[f64], qdd: &[f64], tau: &mut [f64]) -> Result<()> {
        (**self).inverse(q, qd, qdd, tau)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn exact_rne_matches_simulator_model() {
        let mut ff = Rne::perturbed("two-link", 0.0, 1).unwrap();
        let model = crate::robots::bundled()
            .get("two-link")
            .unwrap()
            .model()
            .unwrap();
        let mut data = Data::new(&model);
        let (q, qd, qdd) = ([0.3, -0.2], [0.5, 1.0], [-1.0, 2.0]);
        let mut tau = [0.0; 2];
        ff.inverse(&q, &qd, &qdd, &mut tau).unwrap();
        let want = delan_sim::rnea(&model, &mut data, &q, &qd, &qdd);
        assert!((tau[0] - want[0]).abs() < 1e-12 && (tau[1] - want[1]).abs() < 1e-12);
    }

    #[test]
    fn perturbed_rne_differs_but_not_wildly() {
        let mut exact = Rne::perturbed("two-link", 0.0, 1).unwrap();
        let mut off = Rne::perturbed("two-link", 0.2, 1).unwrap();
        let (q, qd, qdd) = ([0.3, -0.2], [0.5, 1.0], [-1.0, 2.0]);
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        exact.inverse(&q, &qd, &qdd, &mut a).unwrap();
        off.inverse(&q, &qd, &qdd, &mut b).unwrap();
        let rel = ((a[0] - b[0]).abs() + (a[1] - b[1]).abs()) / (a[0].abs() + a[1].abs());
        assert!(rel > 1e-3 && rel < 2.0, "relative change {rel}");
    }

    /// The perturbation as it was before `Model::scale_link_inertias`: the URDF's text
    /// rewritten line by line (one factor per `<inertial` line, applied to the `<mass` and
    /// `<inertia` lines after it), kept here to show the new one gives the same numbers.
    fn text_perturbed_urdf(text: &str, sigma: f64, seed: u64, stream: u64) -> String {
        let normal = Normal::new(0.0, sigma).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        let mut out = String::with_capacity(text.len());
        let mut factor = 1.0;
        for line in text.split_inclusive('\n') {
            let trimmed = line.trim_start();
            if trimmed.starts_with("<inertial") {
                factor = (1.0 + normal.sample(&mut rng)).clamp(0.2, 5.0);
            }
            if trimmed.starts_with("<mass") || trimmed.starts_with("<inertia ") {
                out.push_str(&scale_attributes(line, factor));
            } else {
                out.push_str(line);
            }
        }
        out
    }

    /// Every numeric `name="number"` attribute value of a line times `factor`.
    fn scale_attributes(line: &str, factor: f64) -> String {
        let mut out = String::with_capacity(line.len() + 16);
        let mut rest = line;
        while let Some(start) = rest.find("=\"") {
            out.push_str(&rest[..start + 2]);
            rest = &rest[start + 2..];
            let end = rest.find('"').unwrap_or(rest.len());
            let value = &rest[..end];
            match value.trim().parse::<f64>() {
                Ok(v) => out.push_str(&format!("{}", v * factor)),
                Err(_) => out.push_str(value),
            }
            rest = &rest[end..];
        }
        out.push_str(rest);
        out
    }

    #[test]
    fn scaled_link_inertias_equal_the_rewritten_urdf_to_the_bit() {
        // Streams 0 and 1 are the RNE model's and the plant's; sigma 10 reaches both clamps.
        let mut ratios = Vec::new();
        for robot in crate::robots::bundled().iter() {
            let nominal = robot.model().unwrap();
            for (sigma, seed, stream) in [(0.1, 0, 1), (0.1, 0, 0), (0.3, 7, 0), (10.0, 3, 1)] {
                let new = robot.perturbed_model(sigma, seed, stream).unwrap();
                let text = text_perturbed_urdf(&robot.urdf.text, sigma, seed, stream);
                let old = delan_sim::model_from_str(&text, &robot.urdf.options).unwrap();
                let at = format!("{} sigma {sigma} seed {seed} stream {stream}", robot.name);
                assert_eq!(new, old, "{at}");
                assert_ne!(new, nominal, "{at}");
                let declared = nominal.link_inertials().iter().zip(new.link_inertials());
                ratios.extend(
                    declared
                        .filter(|(a, _)| a.declared)
                        .map(|(a, b)| b.mass / a.mass),
                );
            }
            assert_eq!(robot.perturbed_model(0.0, 5, 1).unwrap(), nominal);
        }
        assert!(ratios.iter().any(|r| (r - 5.0).abs() < 1e-12), "{ratios:?}");
        assert!(ratios.iter().any(|r| (r - 0.2).abs() < 1e-12), "{ratios:?}");
    }

    #[test]
    fn a_bad_sigma_is_refused() {
        let mut m = crate::robots::bundled()
            .get("two-link")
            .unwrap()
            .model()
            .unwrap();
        for sigma in [-0.1, f64::NAN, f64::INFINITY] {
            let e = crate::robots::perturb_inertias(&mut m, sigma, 0, 0)
                .unwrap_err()
                .to_string();
            assert!(e.contains("inertia perturbation"), "{e}");
        }
    }

    #[test]
    fn attribute_scaling_keeps_non_numbers() {
        let s = scale_attributes("<mass value=\"2.0\" name=\"x\"/>", 1.5);
        assert_eq!(s, "<mass value=\"3\" name=\"x\"/>");
    }
}
