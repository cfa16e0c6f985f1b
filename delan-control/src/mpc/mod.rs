//! Model-predictive control with a forward model (thesis 5.7): model-predictive path
//! integral control (MPPI, Williams et al. 2017) over any [`ForwardStep`](delan_core::rollout::ForwardStep) — a learned
//! model's predictor, or delan-sim's ABA ([`crate::rigid_step::RigidStep`]) — and the
//! closed loop that tracks a reference on a plant with it ([`track`](fn@crate::mpc::track)).
//!
//! Each control step, with the plan U = (u_0 .. u_{H-1}) and the measured state x_0:
//!
//! ```text
//! sample   eps_k,t = a eps_k,t-1 + sqrt(1 - a^2) sigma z_k,t,  z ~ N(0, I),  k = 1..K-1
//!          (eps_0 = 0: the plan itself is one of the K candidates)
//! roll out x_k,t+1 = x_k,t + step(f, x_k,t, clamp(u_t + eps_k,t)),   t = 0..H-1
//! cost     S_k = sum_t sum_j wq_j (q - q*)^2 + wqd_j (qd - qd*)^2 + r sum_j (u_j / sigma_j)^2
//!          (errors after each step against the reference at that time)
//! weights  w_k = exp(-(S_k - min S) / (lambda (mean S - min S)))   (a temperature relative
//!          to the spread of this step's costs, so one lambda serves every robot)
//! update   u_t += sum_k w_k eps_k,t / sum_k w_k
//! ```
//!
//! then u_0 is applied for one control period and the plan shifts by one step (its last
//! entry repeated). A candidate whose rollout leaves the finite numbers, or whose model
//! refuses a state (a mass matrix that does not factor), costs +inf; a step at which every
//! candidate does is a planning failure and keeps the plan.
//!
//! ```
//! use delan_control::mpc::{Mppi, MppiConfig};
//! use delan_core::rollout::ForwardStep;
//! // A unit mass, qdd = tau, asked to hold q = 1 from rest at q = 0.
//! struct Mass;
//! impl ForwardStep for Mass {
//!     fn n_dof(&self) -> usize { 1 }
//!     fn accelerations(&mut self, _q: &[f64], _qd: &[f64], tau: &[f64], qdd: &mut [f64])
//!         -> delan_core::Result<()> {
//!         qdd.copy_from_slice(tau);
//!         Ok(())
//!     }
//! }
//! let cfg = MppiConfig { samples: 64, horizon: 20, dt: 0.05, ..MppiConfig::default() };
//! let mut mppi = Mppi::new(&cfg, &[1.0], &[0.0], 1).unwrap();
//! let (mut q, mut qd) = (vec![0.0], vec![0.0]);
//! let target = vec![1.0; 20];
//! for _ in 0..100 {
//!     let u = mppi.plan(&mut Mass, &q, &qd, &target, &vec![0.0; 20]).unwrap().to_vec();
//!     qd[0] += 0.05 * u[0];
//!     q[0] += 0.05 * qd[0];
//! }
//! assert!((q[0] - 1.0).abs() < 0.05, "q = {}", q[0]);
//! ```
mod track;

pub use track::{track, TrackReport, DIVERGED_RAD};

use crate::error::{Error, Result};
use delan_core::rollout::{step, ForwardStep, Integrator, StepScratch};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// MPPI's settings. The noise scale and the weights are per joint; `sigma` is given by the
/// caller (see [`Mppi::new`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MppiConfig {
    /// Control period and planning step, s.
    pub dt: f64,
    /// Planning steps: the horizon is `horizon x dt` seconds.
    pub horizon: usize,
    /// Candidate torque sequences K per control step (the plan itself among them).
    pub samples: usize,
    /// Relative temperature lambda (see the module's equations); small: greedy.
    pub temperature: f64,
    /// Time correlation a of the sampled noise, 0 <= a < 1 (0: white).
    pub correlation: f64,
    /// Weight of the squared velocity error relative to the position error's 1.
    pub velocity_weight: f64,
    /// Weight r of the torque cost sum_j (u_j / sigma_j)^2.
    pub effort_weight: f64,
    /// Sampling rounds per control step.
    pub iterations: usize,
    /// Sampling rounds at the first control step (the plan starts at zero torque).
    pub warmup: usize,
    /// How the candidates are integrated over each planning step.
    pub integrator: Integrator,
}

impl Default for MppiConfig {
    fn default() -> Self {
        Self {
            dt: 0.01,
            horizon: 25,
            samples: 128,
            temperature: 0.1,
            correlation: 0.5,
            velocity_weight: 0.01,
            effort_weight: 1e-4,
            iterations: 1,
            warmup: 20,
            integrator: Integrator::SymplecticEuler,
        }
    }
}

/// The most candidates or planning steps a configuration may ask for.
pub const MAX_SAMPLES: usize = 1 << 16;
/// The most planning steps.
pub const MAX_HORIZON: usize = 10_000;

impl MppiConfig {
    /// Rejects settings MPPI cannot run with, naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, v: String, why: &str| {
            Err(Error::Config(format!("mppi.{field} = {v}: {why}")))
        };
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad("dt", self.dt.to_string(), "must be positive");
        }
        if self.horizon == 0 || self.horizon > MAX_HORIZON {
            return bad(
                "horizon",
                self.horizon.to_string(),
                "must be 1 to 10,000 steps",
            );
        }
        if self.samples < 2 || self.samples > MAX_SAMPLES {
            return bad("samples", self.samples.to_string(), "must be 2 to 65,536");
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return bad(
                "temperature",
                self.temperature.to_string(),
                "must be positive",
            );
        }
        if !(0.0..1.0).contains(&self.correlation) {
            return bad(
                "correlation",
                self.correlation.to_string(),
                "must be in [0, 1)",
            );
        }
        for (f, v) in [
            ("velocity_weight", self.velocity_weight),
            ("effort_weight", self.effort_weight),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, v.to_string(), "must be finite and non-negative");
            }
        }
        if self.iterations == 0 || self.iterations > 1000 || self.warmup > 100_000 {
            return bad(
                "iterations / warmup",
                format!("{} / {}", self.iterations, self.warmup),
                "iterations 1 to 1,000, warmup at most 100,000",
            );
        }
        Ok(())
    }
}

/// The planner: the plan, the noise and every buffer, sized once (a control step
/// allocates nothing).
pub struct Mppi {
    pub(super) cfg: MppiConfig,
    pub(super) n: usize,
    sigma: Vec<f64>,
    limit: Vec<f64>,
    /// The plan, (H, n).
    plan: Vec<f64>,
    /// Sampled noise, (K, H, n), clamped so that u + eps stays within the limits.
    eps: Vec<f64>,
    cost: Vec<f64>,
    q: Vec<f64>,
    qd: Vec<f64>,
    u: Vec<f64>,
    /// The candidates' states before the current planning step.
    q_back: Vec<f64>,
    qd_back: Vec<f64>,
    scratch: StepScratch,
    one: StepScratch,
    rng: ChaCha8Rng,
    first: bool,
    failures: usize,
}

impl Mppi {
    /// A planner for `cfg` with noise scale `sigma` (N m per joint, > 0) and torque limits
    /// `limit` (N m per joint; 0 or inf: none), its noise seeded by `seed`.
    pub fn new(cfg: &MppiConfig, sigma: &[f64], limit: &[f64], seed: u64) -> Result<Self> {
        cfg.validate()?;
        let n = sigma.len();
        if n == 0 || limit.len() != n {
            return Err(Error::Config(format!(
                "mppi: {} noise scales and {} torque limits; need one of each per joint",
                n,
                limit.len()
            )));
        }
        if let Some(s) = sigma.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(Error::Config(format!(
                "mppi: noise scale {s} N m: must be positive and finite"
            )));
        }
        let (k, h) = (cfg.samples, cfg.horizon);
        Ok(Self {
            cfg: cfg.clone(),
            n,
            sigma: sigma.to_vec(),
            limit: limit
                .iter()
                .map(|l| if *l > 0.0 { *l } else { f64::INFINITY })
                .collect(),
            plan: vec![0.0; h * n],
            eps: vec![0.0; k * h * n],
            cost: vec![0.0; k],
            q: vec![0.0; k * n],
            qd: vec![0.0; k * n],
            u: vec![0.0; k * n],
            q_back: vec![0.0; k * n],
            qd_back: vec![0.0; k * n],
            scratch: StepScratch::new(k * n),
            one: StepScratch::new(n),
            rng: ChaCha8Rng::seed_from_u64(seed),
            first: true,
            failures: 0,
        })
    }

    /// Control steps at which every candidate failed (the plan was kept).
    pub fn failures(&self) -> usize {
        self.failures
    }

    /// The current plan, (H, n).
    pub fn current_plan(&self) -> &[f64] {
        &self.plan
    }

    /// Plans from the state (q, qd) against the reference positions and velocities of the
    /// next H steps, `q_ref`, `qd_ref` ((H, n) each: the reference after step t is row t),
    /// and returns the torque to apply now; then shifts the plan. Errors only on wrong
    /// lengths: a model that fails is the candidates' cost.
    pub fn plan(
        &mut self,
        model: &mut dyn ForwardStep,
        q: &[f64],
        qd: &[f64],
        q_ref: &[f64],
        qd_ref: &[f64],
    ) -> Result<&[f64]> {
        let (n, h) = (self.n, self.cfg.horizon);
        if model.n_dof() != n || q.len() != n || qd.len() != n {
            return Err(Error::Config(format!(
                "mppi: a {n}-joint planner given a {}-joint model and a state of {} / {}",
                model.n_dof(),
                q.len(),
                qd.len()
            )));
        }
        if q_ref.len() != h * n || qd_ref.len() != h * n {
            return Err(Error::Config(format!(
                "mppi: the reference must hold horizon x joints = {} values, got {} / {}",
                h * n,
                q_ref.len(),
                qd_ref.len()
            )));
        }
        let rounds = if self.first {
            self.cfg.warmup.max(self.cfg.iterations)
        } else {
            self.cfg.iterations
        };
        self.first = false;
        let mut failed = false;
        for _ in 0..rounds {
            failed = !self.round(model, q, qd, q_ref, qd_ref);
        }
        if failed {
            self.failures += 1;
        }
        // Apply u_0; the plan shifts, its last step repeated.
        self.u[..n].copy_from_slice(&self.plan[..n]);
        self.plan.copy_within(n.., 0);
        Ok(&self.u[..n])
    }

    /// One sampling round: sample, roll out, weigh, update the plan. False if every
    /// candidate failed.
    fn round(
        &mut self,
        model: &mut dyn ForwardStep,
        q0: &[f64],
        qd0: &[f64],
        q_ref: &[f64],
        qd_ref: &[f64],
    ) -> bool {
        let (n, h, k) = (self.n, self.cfg.horizon, self.cfg.samples);
        let a = self.cfg.correlation;
        let b = (1.0 - a * a).sqrt();
        // Noise, clamped so that the applied torque respects the limits.
        for s in 0..k {
            for t in 0..h {
                for j in 0..n {
                    let i = (s * h + t) * n + j;
                    let e = if s == 0 {
                        0.0
                    } else {
                        let z: f64 = StandardNormal.sample(&mut self.rng);
                        let prev = if t == 0 { 0.0 } else { self.eps[i - n] };
                        a * prev + b * self.sigma[j] * z
                    };
                    let u = (self.plan[t * n + j] + e).clamp(-self.limit[j], self.limit[j]);
                    self.eps[i] = u - self.plan[t * n + j];
                }
            }
        }
        for s in 0..k {
            self.q[s * n..(s + 1) * n].copy_from_slice(q0);
            self.qd[s * n..(s + 1) * n].copy_from_slice(qd0);
        }
        self.cost.fill(0.0);
        let (wv, r) = (self.cfg.velocity_weight, self.cfg.effort_weight);
        for t in 0..h {
            for s in 0..k {
                for j in 0..n {
                    self.u[s * n + j] = self.plan[t * n + j] + self.eps[(s * h + t) * n + j];
                }
            }
            self.advance(model);
            for s in 0..k {
                if !self.cost[s].is_finite() {
                    continue;
                }
                let mut c = 0.0;
                for j in 0..n {
                    let dq = self.q[s * n + j] - q_ref[t * n + j];
                    let dv = self.qd[s * n + j] - qd_ref[t * n + j];
                    let u = self.u[s * n + j] / self.sigma[j];
                    c += dq * dq + wv * dv * dv + r * u * u;
                }
                self.cost[s] = if c.is_finite() {
                    self.cost[s] + c
                } else {
                    f64::INFINITY
                };
            }
        }
        let min = self.cost.iter().copied().fold(f64::INFINITY, f64::min);
        if !min.is_finite() {
            return false;
        }
        let finite: Vec<f64> = self
            .cost
            .iter()
            .copied()
            .filter(|c| c.is_finite())
            .collect();
        let mean = finite.iter().sum::<f64>() / finite.len() as f64;
        let scale = self.cfg.temperature * (mean - min);
        // All candidates equal (or one left): the plan's own, unchanged. (mean - min is
        // finite and >= 0 here, so this is scale == 0.)
        if scale <= 0.0 {
            return true;
        }
        let mut total = 0.0;
        for c in self.cost.iter_mut() {
            *c = if c.is_finite() {
                (-(*c - min) / scale).exp()
            } else {
                0.0
            };
            total += *c;
        }
        for t in 0..h {
            for j in 0..n {
                let mut du = 0.0;
                for s in 0..k {
                    du += self.cost[s] * self.eps[(s * h + t) * n + j];
                }
                self.plan[t * n + j] += du / total;
            }
        }
        true
    }

    /// One planning step of every live candidate under `self.u`; a candidate whose model
    /// call fails or whose state stops being finite gets cost +inf and is frozen at a
    /// finite state (so the next batched call does not fail on it).
    fn advance(&mut self, model: &mut dyn ForwardStep) {
        let (n, dt, integrator) = (self.n, self.cfg.dt, self.cfg.integrator);
        self.q_back.copy_from_slice(&self.q);
        self.qd_back.copy_from_slice(&self.qd);
        let batched = step(
            model,
            integrator,
            dt,
            &mut self.q,
            &mut self.qd,
            &self.u,
            &mut self.scratch,
        );
        if batched.is_err() {
            // Some candidate's state made the model fail (a mass matrix that does not
            // factor there): step them one at a time from the saved states, so only those
            // fail.
            for s in 0..self.cost.len() {
                let r = s * n..(s + 1) * n;
                self.q[r.clone()].copy_from_slice(&self.q_back[r.clone()]);
                self.qd[r.clone()].copy_from_slice(&self.qd_back[r.clone()]);
                if !self.cost[s].is_finite() {
                    continue;
                }
                let ok = step(
                    model,
                    integrator,
                    dt,
                    &mut self.q[r.clone()],
                    &mut self.qd[r.clone()],
                    &self.u[r.clone()],
                    &mut self.one,
                );
                if ok.is_err() {
                    self.q[r.clone()].fill(f64::NAN);
                }
            }
        }
        for s in 0..self.cost.len() {
            let r = s * n..(s + 1) * n;
            if !self.q[r.clone()]
                .iter()
                .chain(&self.qd[r.clone()])
                .all(|v| v.is_finite())
            {
                self.cost[s] = f64::INFINITY;
                self.q[r.clone()].copy_from_slice(&self.q_back[r.clone()]);
                self.qd[r.clone()].copy_from_slice(&self.qd_back[r]);
            }
        }
    }
}
