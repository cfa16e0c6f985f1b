//! A fixed-step simulator of a [`Model`]: state `(q, qd)`, torque input held constant over each
//! step, optional joint friction and seeded Gaussian sensor noise.
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::algorithms::aba::aba;
use crate::algorithms::energy::total_energy;
use crate::data::Data;
use crate::error::{Error, Result};
use crate::friction::Friction;
use crate::model::Model;

/// Time integration scheme of [`Simulator::step`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Integrator {
    /// Semi-implicit (symplectic) Euler: `qd' = qd + dt qdd(q, qd)`, `q' = q + dt qd'`.
    SemiImplicitEuler,
    /// Classical fourth-order Runge-Kutta on `x = (q, qd)`, `x' = (qd, qdd(q, qd))`.
    Rk4,
}

/// Standard deviations of zero-mean Gaussian noise added to the measured `q`, `qd`, `qdd`, and
/// the seed of its random stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorNoise {
    /// Position noise, rad (or m).
    pub q_std: f64,
    /// Velocity noise, rad/s.
    pub qd_std: f64,
    /// Acceleration noise, rad/s^2.
    pub qdd_std: f64,
    /// Seed: the same seed gives the same noise.
    pub seed: u64,
}

/// Settings of a [`Simulator`].
#[derive(Clone, Debug, PartialEq)]
pub struct SimulatorConfig {
    /// Step length, s.
    pub dt: f64,
    /// Integration scheme.
    pub integrator: Integrator,
    /// Joint friction the plant adds (`None`: frictionless).
    pub friction: Option<Friction>,
    /// Sensor noise on the measurements (`None`: exact measurements).
    pub noise: Option<SensorNoise>,
}

impl SimulatorConfig {
    /// RK4 at step `dt`, frictionless, exact measurements.
    pub fn new(dt: f64) -> Self {
        Self {
            dt,
            integrator: Integrator::Rk4,
            friction: None,
            noise: None,
        }
    }

    /// With another integrator.
    pub fn integrator(mut self, integrator: Integrator) -> Self {
        self.integrator = integrator;
        self
    }

    /// With joint friction.
    pub fn friction(mut self, friction: Friction) -> Self {
        self.friction = Some(friction);
        self
    }

    /// With sensor noise.
    pub fn noise(mut self, noise: SensorNoise) -> Self {
        self.noise = Some(noise);
        self
    }
}

/// One measurement: time, (noisy) state and acceleration at the start of a step, and the
/// torque applied during it.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Time, s.
    pub t: f64,
    /// Measured positions.
    pub q: Vec<f64>,
    /// Measured velocities.
    pub qd: Vec<f64>,
    /// Measured accelerations (the plant's `qdd` under the applied torque, friction included).
    pub qdd: Vec<f64>,
    /// Applied torque.
    pub tau: Vec<f64>,
}

struct Noise {
    rng: ChaCha8Rng,
    q: Option<Normal<f64>>,
    qd: Option<Normal<f64>>,
    qdd: Option<Normal<f64>>,
}

fn normal(std: f64, what: &str) -> Result<Option<Normal<f64>>> {
    if !std.is_finite() || std < 0.0 {
        return Err(Error::InvalidSetting(format!(
            "{what} noise standard deviation {std} must be finite and non-negative"
        )));
    }
    if std == 0.0 {
        return Ok(None);
    }
    Normal::new(0.0, std)
        .map(Some)
        .map_err(|e| Error::InvalidSetting(e.to_string()))
}

/// The plant: integrates `M(q) qdd + c(q, qd) + g(q) + tau_f(qd) = tau` at a fixed step.
/// Everything is allocated in [`Simulator::new`]; [`Simulator::step`] allocates nothing.
pub struct Simulator {
    model: Model,
    data: Data,
    config: SimulatorConfig,
    t: f64,
    q: Vec<f64>,
    qd: Vec<f64>,
    // Scratch for the integrators.
    q_tmp: Vec<f64>,
    qd_tmp: Vec<f64>,
    tau_eff: Vec<f64>,
    k_qd: [Vec<f64>; 4],
    k_qdd: [Vec<f64>; 4],
    true_qdd: Vec<f64>,
    sample: Sample,
    noise: Option<Noise>,
}

fn check_finite(what: &'static str, x: &[f64]) -> Result<()> {
    if x.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFinite { what })
    }
}

impl Simulator {
    /// A simulator at rest at `q = 0`, `t = 0`.
    pub fn new(model: Model, config: SimulatorConfig) -> Result<Self> {
        if !(config.dt.is_finite() && config.dt > 0.0) {
            return Err(Error::InvalidSetting(format!(
                "dt {} must be finite and positive",
                config.dt
            )));
        }
        let n = model.nv();
        if let Some(f) = &config.friction {
            if f.viscous.len() != n || f.coulomb.len() != n {
                return Err(Error::DimensionMismatch {
                    what: "friction coefficients",
                    expected: n,
                    got: f.viscous.len().min(f.coulomb.len()),
                });
            }
            if !(f.velocity_eps.is_finite() && f.velocity_eps > 0.0) {
                return Err(Error::InvalidSetting(
                    "friction velocity_eps must be finite and positive".to_string(),
                ));
            }
            check_finite("friction coefficients", &f.viscous)?;
            check_finite("friction coefficients", &f.coulomb)?;
            if let Some(st) = &f.stribeck {
                if st.levels.len() != n {
                    return Err(Error::DimensionMismatch {
                        what: "Stribeck levels",
                        expected: n,
                        got: st.levels.len(),
                    });
                }
                check_finite("Stribeck levels", &st.levels)?;
                if !(st.velocity.is_finite() && st.velocity > 0.0) {
                    return Err(Error::InvalidSetting(
                        "friction Stribeck velocity must be finite and positive".to_string(),
                    ));
                }
            }
        }
        let noise = match &config.noise {
            None => None,
            Some(s) => Some(Noise {
                rng: ChaCha8Rng::seed_from_u64(s.seed),
                q: normal(s.q_std, "q")?,
                qd: normal(s.qd_std, "qd")?,
                qdd: normal(s.qdd_std, "qdd")?,
            }),
        };
        let data = Data::new(&model);
        let z = vec![0.0; n];
        Ok(Self {
            model,
            data,
            config,
            t: 0.0,
            q: z.clone(),
            qd: z.clone(),
            q_tmp: z.clone(),
            qd_tmp: z.clone(),
            tau_eff: z.clone(),
            k_qd: [z.clone(), z.clone(), z.clone(), z.clone()],
            k_qdd: [z.clone(), z.clone(), z.clone(), z.clone()],
            true_qdd: z.clone(),
            sample: Sample {
                t: 0.0,
                q: z.clone(),
                qd: z.clone(),
                qdd: z.clone(),
                tau: z,
            },
            noise,
        })
    }

    /// The model simulated.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Replaces one URDF link's inertial parameters in the simulated model (a payload picked
    /// up or dropped), from the next [`Simulator::step`] on; state and time are kept. The
    /// checks of [`Model::set_link_inertial`] apply, and on an error nothing changes.
    pub fn set_link_inertial(&mut self, inertial: crate::LinkInertial) -> Result<()> {
        self.model.set_link_inertial(inertial)
    }

    /// The settings.
    pub fn config(&self) -> &SimulatorConfig {
        &self.config
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// True positions.
    pub fn q(&self) -> &[f64] {
        &self.q
    }

    /// True velocities.
    pub fn qd(&self) -> &[f64] {
        &self.qd
    }

    /// True accelerations of the last step (at its start).
    pub fn true_qdd(&self) -> &[f64] {
        &self.true_qdd
    }

    /// The last measurement.
    pub fn last_sample(&self) -> &Sample {
        &self.sample
    }

    /// Sets the state (time unchanged). Lengths must be `nv` and values finite.
    pub fn set_state(&mut self, q: &[f64], qd: &[f64]) -> Result<()> {
        self.model.check_len("q", q)?;
        self.model.check_len("qd", qd)?;
        check_finite("q", q)?;
        check_finite("qd", qd)?;
        self.q.copy_from_slice(q);
        self.qd.copy_from_slice(qd);
        Ok(())
    }

    /// Sets the time, s.
    pub fn set_time(&mut self, t: f64) -> Result<()> {
        if !t.is_finite() {
            return Err(Error::NonFinite { what: "time" });
        }
        self.t = t;
        Ok(())
    }

    /// Total mechanical energy `T + V` of the true state.
    pub fn energy(&mut self) -> f64 {
        total_energy(&self.model, &mut self.data, &self.q, &self.qd)
    }

    /// Advances one step `dt` under torque `tau` (held constant over the step) and returns the
    /// measurement taken at the start of the step. A non-finite `tau`, or a step whose result
    /// is not finite, is an error and leaves the state unchanged.
    pub fn step(&mut self, tau: &[f64]) -> Result<&Sample> {
        self.model.check_len("tau", tau)?;
        check_finite("tau", tau)?;
        let n = self.model.nv();
        let dt = self.config.dt;
        // k1 at the current state: also the measured acceleration.
        accel(
            &self.model,
            &mut self.data,
            self.config.friction.as_ref(),
            &mut self.tau_eff,
            &self.q,
            &self.qd,
            tau,
            &mut self.k_qdd[0],
        );
        self.true_qdd.copy_from_slice(&self.k_qdd[0]);
        match self.config.integrator {
            Integrator::SemiImplicitEuler => {
                for i in 0..n {
                    self.qd_tmp[i] = self.qd[i] + dt * self.k_qdd[0][i];
                    self.q_tmp[i] = self.q[i] + dt * self.qd_tmp[i];
                }
            }
            Integrator::Rk4 => {
                self.k_qd[0].copy_from_slice(&self.qd);
                for s in 1..4 {
                    let h = if s == 3 { dt } else { 0.5 * dt };
                    for i in 0..n {
                        self.q_tmp[i] = self.q[i] + h * self.k_qd[s - 1][i];
                        self.k_qd[s][i] = self.qd[i] + h * self.k_qdd[s - 1][i];
                    }
                    accel(
                        &self.model,
                        &mut self.data,
                        self.config.friction.as_ref(),
                        &mut self.tau_eff,
                        &self.q_tmp,
                        &self.k_qd[s],
                        tau,
                        &mut self.k_qdd[s],
                    );
                }
                let w = dt / 6.0;
                for i in 0..n {
                    self.q_tmp[i] = self.q[i]
                        + w * (self.k_qd[0][i]
                            + 2.0 * self.k_qd[1][i]
                            + 2.0 * self.k_qd[2][i]
                            + self.k_qd[3][i]);
                    self.qd_tmp[i] = self.qd[i]
                        + w * (self.k_qdd[0][i]
                            + 2.0 * self.k_qdd[1][i]
                            + 2.0 * self.k_qdd[2][i]
                            + self.k_qdd[3][i]);
                }
            }
        }
        check_finite("simulated state", &self.q_tmp)?;
        check_finite("simulated state", &self.qd_tmp)?;
        check_finite("simulated acceleration", &self.true_qdd)?;

        self.sample.t = self.t;
        self.sample.q.copy_from_slice(&self.q);
        self.sample.qd.copy_from_slice(&self.qd);
        self.sample.qdd.copy_from_slice(&self.true_qdd);
        self.sample.tau.copy_from_slice(tau);
        if let Some(noise) = &mut self.noise {
            add_noise(&mut noise.rng, noise.q.as_ref(), &mut self.sample.q);
            add_noise(&mut noise.rng, noise.qd.as_ref(), &mut self.sample.qd);
            add_noise(&mut noise.rng, noise.qdd.as_ref(), &mut self.sample.qdd);
        }
        std::mem::swap(&mut self.q, &mut self.q_tmp);
        std::mem::swap(&mut self.qd, &mut self.qd_tmp);
        self.t += dt;
        Ok(&self.sample)
    }
}

fn add_noise(rng: &mut ChaCha8Rng, d: Option<&Normal<f64>>, x: &mut [f64]) {
    if let Some(d) = d {
        for v in x {
            *v += d.sample(rng);
        }
    }
}

/// `qdd = ABA(q, qd, tau - tau_f(qd))` into `out`.
#[allow(clippy::too_many_arguments)]
fn accel(
    model: &Model,
    data: &mut Data,
    friction: Option<&Friction>,
    tau_eff: &mut [f64],
    q: &[f64],
    qd: &[f64],
    tau: &[f64],
    out: &mut [f64],
) {
    match friction {
        Some(f) => {
            f.torque_into(qd, tau_eff);
            for (e, t) in tau_eff.iter_mut().zip(tau) {
                *e = t - *e;
            }
        }
        None => tau_eff.copy_from_slice(tau),
    }
    let qdd = aba(model, data, q, qd, tau_eff);
    out.copy_from_slice(qdd.as_slice());
}
