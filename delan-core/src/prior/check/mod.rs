//! The prior conformance kit: one call that checks a prior against independent references,
//! for the shipped priors' tests and for yours.
//!
//! [`check`] builds small DeLaNs with the prior (n_dof 2 and 3 by default, width 8, depth 2,
//! f64, the prior's default settings or [`CheckOptions::config`] over them), moves every
//! weight off its initial value (so terms that start at exactly zero, such as a residual's
//! output layer or a torque offset, are exercised too), draws a few seeded random states
//! (q, qd, qdd) and runs these checks ([`Check`]):
//!
//! | check | what | tolerance |
//! |---|---|---|
//! | `mass-symmetric` | H(q, qd) = H^T | 1e-12 |
//! | `mass-pd` | Cholesky of H succeeds, smallest eigenvalue > 0 (where [`Properties::mass_matrix_pd`](crate::prior::Properties::mass_matrix_pd) claims it) | > 0 |
//! | `inertia-fd` | d tau / d qdd by central differences = H(q, qd) | 1e-10 |
//! | `coriolis-fd` | c = dH/dt qd - 1/2 d/dq (qd^T H qd), dH/dq by central differences of H(q) | 1e-6 |
//! | `velocity-jacobian-fd` | sym(d tau(q, qd, 0) / d qd) = dH/dt (any Lagrangian L(q, qd)) | 1e-6 |
//! | `gravity-fd` | g = dV/dq by central differences of V(q); without V, for a black-box Lagrangian, dg/dq symmetric | 1e-6 |
//! | `decomposition` | H qdd + c + g + tau_nc = tau; parts named as [`Prior::non_conservative`](crate::prior::Prior::non_conservative); for a structural decomposition, the three-evaluation definition on the conservative part | 1e-10 |
//! | `weight-gradients-fd` | autograd gradient of the training loss (normalised, power term on) = central differences, for up to 3 entries of every parameter | 1e-6 |
//! | `save-reload` | checkpoint save, load through the registry: same configuration, bit-identical predictions | 0 |
//! | `compiled-f64` | the real-time predictor (the prior's compiled scalar path) = the candle model | 1e-10 |
//! | `compiled-f32` | the same in f32 (forward dynamics by its backward error) | 1e-4 |
//!
//! Errors are relative: max_i |a_i - b_i| / (1 + max_i |b_i|) over each compared vector.
//!
//! What the references are: `coriolis-fd`, `velocity-jacobian-fd` and `gravity-fd` rebuild
//! the Euler-Lagrange terms from other quantities of the model (H(q) and V(q) values alone,
//! no head Jacobian), and `weight-gradients-fd` differences the loss itself, so they are
//! independent of the code they check. `inertia-fd`, `decomposition`, `save-reload` and the
//! compiled checks are consistency checks between two code paths (the inertial term and
//! `mass_matrix`, the parts and the torque, the saved and the reloaded model, the predictor
//! and candle): exact up to rounding, so their tolerances are tight. A prior's gravity term
//! has a reference only where it has a potential V(q) (or, for a black-box Lagrangian, is a
//! gradient); the thesis prior's free gravity head has none, and the report says so.
//! A check that does not apply says why in the report (a prior without a compiled path, a
//! mass matrix that depends on qd, ...); nothing is skipped silently. [`check`] returns the
//! report if every check passed and [`Error::Conformance`] otherwise, whose message names
//! the prior, each failed check, the case, the state and the numbers, followed by the table;
//! [`run`] returns the report either way.
//!
//! A user's prior test is one call:
//!
//! ```
//! use delan_core::prior::{check, CheckOptions, Registry};
//!
//! let registry = Registry::core();
//! // For your prior: `registry.register(MY_ENTRY)?` and `check(&MY_ENTRY, ...)`.
//! let report = check(&delan_core::prior::friction::ENTRY, &registry, &CheckOptions::default())?;
//! println!("{report}");
//! assert!(report.passed());
//! # Ok::<(), delan_core::Error>(())
//! ```
//!
//! [`CheckOptions::skip`] leaves out checks that do not hold for a prior by design (say, a
//! conservative part that is not the Euler-Lagrange torque of any Lagrangian); the report
//! lists them as skipped by the options.
// Index loops over joints and states read like the equations they check.
#![allow(clippy::needless_range_loop)]

use crate::error::{Error, Result};
use crate::io::checkpoint;
use crate::model::{Delan, InverseDynamics, Model, ModelConfig, NetworkConfig};
use crate::nn::activation::Activation;
use crate::nn::features::Features;
use crate::nn::params::Initializer;
use crate::predictor::{Predictor, Real};
use crate::prior::{PriorEntry, Properties, Registry};
use crate::train::{batch_loss, Fit, LossKind, Objective};
use candle_core::{DType, Device, Tensor};
use rand::{Rng, SeedableRng};
use std::fmt;

mod paths;
mod physics;
use paths::{check_compiled, check_save_reload};
use physics::{
    check_coriolis, check_decomposition, check_gravity, check_inertia, check_mass,
    check_velocity_jacobian, check_weight_gradients,
};

/// One check of the kit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Check {
    /// `mass-symmetric`: H(q, qd) equals its transpose.
    MassSymmetric,
    /// `mass-pd`: H factors by Cholesky, where the prior claims it positive definite.
    MassPositiveDefinite,
    /// `inertia-fd`: d tau / d qdd equals H.
    Inertia,
    /// `coriolis-fd`: c is the Euler-Lagrange term of H(q).
    Coriolis,
    /// `velocity-jacobian-fd`: the symmetric part of d tau(q, qd, 0) / d qd is dH/dt.
    VelocityJacobian,
    /// `gravity-fd`: g = dV/dq (or, for a black-box Lagrangian, dg/dq symmetric).
    Gravity,
    /// `decomposition`: the parts sum to the torque.
    Decomposition,
    /// `weight-gradients-fd`: backward() equals central differences of the loss.
    WeightGradients,
    /// `save-reload`: a reloaded checkpoint answers bit for bit the same.
    SaveReload,
    /// `compiled-f64`: the real-time predictor in f64 equals the candle model.
    CompiledF64,
    /// `compiled-f32`: the same in f32.
    CompiledF32,
}

impl Check {
    /// Every check, in the order they run and are reported.
    pub const ALL: [Check; 11] = [
        Check::MassSymmetric,
        Check::MassPositiveDefinite,
        Check::Inertia,
        Check::Coriolis,
        Check::VelocityJacobian,
        Check::Gravity,
        Check::Decomposition,
        Check::WeightGradients,
        Check::SaveReload,
        Check::CompiledF64,
        Check::CompiledF32,
    ];

    /// The name in reports and error messages.
    pub fn name(self) -> &'static str {
        match self {
            Check::MassSymmetric => "mass-symmetric",
            Check::MassPositiveDefinite => "mass-pd",
            Check::Inertia => "inertia-fd",
            Check::Coriolis => "coriolis-fd",
            Check::VelocityJacobian => "velocity-jacobian-fd",
            Check::Gravity => "gravity-fd",
            Check::Decomposition => "decomposition",
            Check::WeightGradients => "weight-gradients-fd",
            Check::SaveReload => "save-reload",
            Check::CompiledF64 => "compiled-f64",
            Check::CompiledF32 => "compiled-f32",
        }
    }

    /// The bound the measured value must keep.
    fn limit(self) -> Limit {
        Limit::AtMost(match self {
            // Two evaluations of the same products in another order: rounding only.
            Check::MassSymmetric => 1e-12,
            Check::MassPositiveDefinite => return Limit::Positive,
            // Central differences of a function affine in qdd with a unit step are exact up
            // to rounding (~1e-15 relative).
            Check::Inertia => 1e-10,
            // Central differences with step h = 1e-5 in f64: truncation h^2 / 6 |f'''| ~ 2e-11
            // and rounding eps |f| / h ~ 2e-11, times the few products of the formula; 1e-6
            // leaves room for curved networks and still catches any wrong term or factor
            // (those are O(1)).
            Check::Coriolis | Check::VelocityJacobian | Check::Gravity => FD_TOL,
            // The same sums in (at most) another order: rounding only.
            Check::Decomposition => 1e-10,
            // Central differences of a loss of order one (targets near the model's own
            // torque) with step 1e-6 in a weight: rounding, a few eps |loss| / h ~ 1e-9 to
            // 1e-8, dominates; 1e-6 as for the forces.
            Check::WeightGradients => FD_TOL,
            // A checkpoint stores f64 weights exactly.
            Check::SaveReload => 0.0,
            // The compiled path runs the same arithmetic in another order (fused kernels,
            // only the lower triangle of L): rounding only.
            Check::CompiledF64 => 1e-10,
            // f32 weights and activations (eps 6e-8) through a few layers and the Coriolis
            // products: ~5e-7 at the default cases; forward dynamics is compared by its
            // backward error (see check_compiled), which the condition of H does not amplify.
            Check::CompiledF32 => 1e-4,
        })
    }
}

impl fmt::Display for Check {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The tolerance of the finite-difference checks of forces and weight gradients.
const FD_TOL: f64 = 1e-6;
/// Step of the central differences in q and qd.
const FD_STEP: f64 = 1e-5;
/// Step of the central differences in a weight.
const WEIGHT_STEP: f64 = 1e-6;

/// The bound of a check: the measured error at most a tolerance, or (`mass-pd`) the
/// smallest eigenvalue strictly positive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Limit {
    AtMost(f64),
    Positive,
}

impl Limit {
    fn holds(self, v: f64) -> bool {
        match self {
            Limit::AtMost(t) => v <= t,
            Limit::Positive => v > 0.0,
        }
    }
}

impl fmt::Display for Limit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Limit::AtMost(0.0) => f.write_str("= 0"),
            Limit::AtMost(t) => write!(f, "<= {t:.0e}"),
            Limit::Positive => f.write_str("> 0"),
        }
    }
}

/// One network shape the kit builds the prior's model with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CheckCase {
    pub n_dof: usize,
    pub width: usize,
    pub depth: usize,
    pub activation: Activation,
    pub features: Features,
}

impl fmt::Display for CheckCase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "n_dof {} ({}x{} {}, {:?} features)",
            self.n_dof, self.depth, self.width, self.activation, self.features
        )
    }
}

/// What [`check`] builds and how many states it tries.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckOptions {
    /// Settings merged over the prior's defaults (as `--prior-config`); `None`: the defaults.
    pub config: Option<serde_json::Value>,
    /// The models to build (default: n_dof 2 with raw features and SoftPlus, n_dof 3 with
    /// trigonometric features and tanh; width 8, depth 2).
    pub cases: Vec<CheckCase>,
    /// Random states (q, qd, qdd) per case.
    pub states: usize,
    /// Seeds the weights, their perturbation and the states.
    pub seed: u64,
    /// Every weight w becomes w + perturb * u, u uniform in [-1, 1], so no term stays at its
    /// initial value (a zero output layer, a zero offset); 0 keeps the initial weights.
    pub perturb: f64,
    /// Checks to leave out (reported as skipped by the options).
    pub skip: Vec<Check>,
}

impl Default for CheckOptions {
    fn default() -> Self {
        let case = |n_dof, activation, features| CheckCase {
            n_dof,
            width: 8,
            depth: 2,
            activation,
            features,
        };
        Self {
            config: None,
            cases: vec![
                case(2, Activation::SOFTPLUS, Features::Raw),
                case(3, Activation::Tanh, Features::Trig),
            ],
            states: 4,
            seed: 0,
            perturb: 0.3,
            skip: Vec::new(),
        }
    }
}

/// How a check ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Passed,
    Failed,
    /// Not applicable to this prior (or left out by the options), with the reason.
    Skipped(String),
}

/// One check's result over all cases and states.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckRow {
    pub check: Check,
    pub outcome: Outcome,
    /// The worst measured value over all cases and states: the largest error, or for
    /// `mass-pd` the smallest eigenvalue; `None` where nothing was measured.
    pub measured: Option<f64>,
    /// Where the worst value was measured (case, state, quantity and numbers).
    pub worst: Option<String>,
    pub limit: Limit,
    /// What was compared, and why a case was left out where one was.
    pub notes: Vec<String>,
    /// Every failure: the case, the state, the quantity and the numbers.
    pub failures: Vec<String>,
}

/// The kit's results for one prior; `Display` prints them as a table.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckReport {
    pub prior: String,
    /// The settings checked.
    pub config: serde_json::Value,
    pub cases: Vec<CheckCase>,
    pub states: usize,
    /// One row per [`Check::ALL`] entry, in that order.
    pub rows: Vec<CheckRow>,
}

impl CheckReport {
    /// True when no check failed.
    pub fn passed(&self) -> bool {
        self.failed().is_empty()
    }

    /// The failed checks.
    pub fn failed(&self) -> Vec<Check> {
        self.rows
            .iter()
            .filter(|r| r.outcome == Outcome::Failed)
            .map(|r| r.check)
            .collect()
    }

    /// The row of one check.
    pub fn row(&self, check: Check) -> &CheckRow {
        self.rows
            .iter()
            .find(|r| r.check == check)
            .expect("a report has a row per check")
    }

    /// The report if every check passed, else [`Error::Conformance`].
    pub fn into_result(self) -> Result<CheckReport> {
        let failed = self.failed();
        if failed.is_empty() {
            return Ok(self);
        }
        Err(Error::Conformance {
            prior: self.prior.clone(),
            failed: failed
                .iter()
                .map(|c| c.name())
                .collect::<Vec<_>>()
                .join(", "),
            report: Box::new(self),
        })
    }
}

impl crate::error::sealed::Sealed for CheckReport {}

impl crate::error::ConformanceReport for CheckReport {
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
}

/// [`Error::Conformance`] holds its report as a `dyn ConformanceReport` (the error type
/// cannot name this module: it sits below it); this gives the report back as itself.
impl std::ops::Deref for dyn crate::error::ConformanceReport {
    type Target = CheckReport;

    fn deref(&self) -> &CheckReport {
        self.as_any()
            .downcast_ref()
            .expect("the trait is sealed: CheckReport is its one implementation")
    }
}

/// At most this many failures are printed per check (the count of the rest is).
const MAX_FAILURES: usize = 4;

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "conformance of prior '{}' ({} cases x {} states; settings {})",
            self.prior,
            self.cases.len(),
            self.states,
            self.config
        )?;
        writeln!(
            f,
            "  {:<22} {:<7} {:>10} {:>9}  note",
            "check", "result", "measured", "limit"
        )?;
        for r in &self.rows {
            let (result, note) = match &r.outcome {
                Outcome::Passed => ("pass", r.notes.first().cloned().unwrap_or_default()),
                Outcome::Failed => ("FAIL", r.notes.first().cloned().unwrap_or_default()),
                Outcome::Skipped(why) => ("skip", why.clone()),
            };
            let measured = r.measured.map_or("-".to_string(), |v| format!("{v:.2e}"));
            writeln!(
                f,
                "  {:<22} {:<7} {:>10} {:>9}  {note}",
                r.check.name(),
                result,
                measured,
                r.limit.to_string()
            )?;
            let shown = usize::from(matches!(r.outcome, Outcome::Passed | Outcome::Failed));
            for extra in r.notes.iter().skip(shown) {
                writeln!(f, "  {:<52}{extra}", "")?;
            }
        }
        for r in self.rows.iter().filter(|r| r.outcome == Outcome::Failed) {
            writeln!(f, "{} failed:", r.check)?;
            for x in r.failures.iter().take(MAX_FAILURES) {
                writeln!(f, "  - {x}")?;
            }
            if r.failures.len() > MAX_FAILURES {
                writeln!(f, "  - ... and {} more", r.failures.len() - MAX_FAILURES)?;
            }
        }
        Ok(())
    }
}

/// Runs the kit on `entry`'s prior and returns the report, or [`Error::Conformance`] if a
/// check failed. `registry` resolves wrapped base priors and reloads the checkpoint; the
/// prior is built from the registry's entry of `entry.name` (`entry` itself is added to a
/// copy of the registry if the name is not registered yet). An error that is not a
/// failed check (settings the prior refuses, a model that cannot be built) is returned as
/// it is.
pub fn check(entry: &PriorEntry, registry: &Registry, opts: &CheckOptions) -> Result<CheckReport> {
    run(entry, registry, opts)?.into_result()
}

/// [`check`], returning the report whether or not the checks passed.
pub fn run(entry: &PriorEntry, registry: &Registry, opts: &CheckOptions) -> Result<CheckReport> {
    if opts.cases.is_empty() || opts.states == 0 {
        return Err(Error::Config(
            "the conformance kit needs at least one case and one state".into(),
        ));
    }
    let mut registry = registry.clone();
    if registry.entry(entry.name).is_err() {
        registry.register(*entry)?;
    }
    let prior = registry.resolve(entry.name, opts.config.as_ref())?;
    let mut acc = Acc::new(&opts.skip);
    for (k, case) in opts.cases.iter().enumerate() {
        let network = NetworkConfig::new(case.n_dof, case.width, case.depth, case.activation)?;
        let config = ModelConfig::Delan {
            network,
            features: case.features,
            prior: prior.clone(),
        };
        let seed = opts.seed.wrapping_add(1000 * k as u64);
        let model = Model::build(&config, &registry, DType::F64, Initializer::new(seed))?;
        perturb(&model, opts.perturb, seed.wrapping_add(1))?;
        let ctx = Ctx::new(&model, &registry, *case, opts.states, seed.wrapping_add(2))?;
        for c in Check::ALL {
            // check_mass records both mass-matrix checks.
            let run = if c == Check::MassSymmetric {
                !(acc.skipped_by_options(c) && acc.skipped_by_options(Check::MassPositiveDefinite))
            } else {
                c != Check::MassPositiveDefinite && !acc.skipped_by_options(c)
            };
            if !run {
                continue;
            }
            let result = match c {
                Check::MassSymmetric | Check::MassPositiveDefinite => check_mass(&ctx, &mut acc),
                Check::Inertia => check_inertia(&ctx, &mut acc),
                Check::Coriolis => check_coriolis(&ctx, &mut acc),
                Check::VelocityJacobian => check_velocity_jacobian(&ctx, &mut acc),
                Check::Gravity => check_gravity(&ctx, &mut acc),
                Check::Decomposition => check_decomposition(&ctx, &mut acc),
                Check::WeightGradients => check_weight_gradients(&ctx, &mut acc),
                Check::SaveReload => check_save_reload(&ctx, &mut acc),
                Check::CompiledF64 => check_compiled::<f64>(&ctx, &mut acc, c),
                Check::CompiledF32 => check_compiled::<f32>(&ctx, &mut acc, c),
            };
            // A model call that errors inside a check fails that check, not the run.
            if let Err(e) = result {
                acc.fail(c, format!("{}: {e}", ctx.case));
            }
        }
    }
    Ok(CheckReport {
        prior: prior.name.clone(),
        config: prior.config.clone(),
        cases: opts.cases.clone(),
        states: opts.states,
        rows: acc.finish(),
    })
}

/// w -> w + perturb * u for every weight, u uniform in [-1, 1], seeded, in name order.
fn perturb(model: &Model, perturb: f64, seed: u64) -> Result<()> {
    if perturb == 0.0 {
        return Ok(());
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for (_, var) in model.params().vars() {
        let v: Vec<f64> = host(var.as_tensor())?
            .into_iter()
            .map(|w| w + perturb * rng.gen_range(-1.0..=1.0))
            .collect();
        var.set(&Tensor::from_vec(v, var.shape(), var.device())?.to_dtype(var.dtype())?)?;
    }
    Ok(())
}

fn host(t: &Tensor) -> Result<Vec<f64>> {
    Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?)
}

/// The relative error max_i |a_i - b_i| / (1 + max_i |b_i|) and the worst index; infinite
/// where a value is not finite or the lengths differ.
fn compare(a: &[f64], b: &[f64]) -> (f64, usize) {
    if a.len() != b.len() {
        return (f64::INFINITY, 0);
    }
    let scale = 1.0 + b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut worst = (0.0, 0);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let e = if x.is_finite() && y.is_finite() {
            (x - y).abs() / scale
        } else {
            f64::INFINITY
        };
        if e > worst.0 {
            worst = (e, i);
        }
    }
    worst
}

fn fmt_vec(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.6}")).collect();
    format!("[{}]", parts.join(", "))
}

/// Rows x ± h e_k of every row of x (n wide): row ((s n + k) 2 + {0: +, 1: -}).
fn bump(x: &[f64], n: usize, h: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(x.len() * 2 * n);
    for row in x.chunks(n) {
        for k in 0..n {
            for sign in [1.0, -1.0] {
                let start = out.len();
                out.extend_from_slice(row);
                out[start + k] += sign * h;
            }
        }
    }
    out
}

/// Every row of x (n wide) `times` times.
fn repeat(x: &[f64], n: usize, times: usize) -> Vec<f64> {
    x.chunks(n)
        .flat_map(|r| std::iter::repeat_n(r, times).flatten().copied())
        .collect()
}

/// Central differences from outputs y (m wide) at the rows of [`bump`]: [s][k][j] =
/// (y(x_s + h e_k) - y(x_s - h e_k))_j / 2h.
fn central(y: &[f64], n: usize, m: usize, h: f64) -> Vec<f64> {
    let states = y.len() / (2 * n * m);
    let mut d = vec![0.0; states * n * m];
    for s in 0..states {
        for k in 0..n {
            let p = (s * n + k) * 2 * m;
            for j in 0..m {
                d[(s * n + k) * m + j] = (y[p + j] - y[p + m + j]) / (2.0 * h);
            }
        }
    }
    d
}

/// Per-check accumulated results.
struct Acc {
    rows: Vec<CheckRow>,
    /// Per row: the reasons cases were skipped, "case: reason" and the plain reason.
    skips: Vec<Vec<(String, String)>>,
    by_options: Vec<Check>,
}

impl Acc {
    fn new(skip: &[Check]) -> Self {
        Self {
            rows: Check::ALL
                .iter()
                .map(|&check| CheckRow {
                    check,
                    outcome: Outcome::Passed,
                    measured: None,
                    worst: None,
                    limit: check.limit(),
                    notes: Vec::new(),
                    failures: Vec::new(),
                })
                .collect(),
            skips: vec![Vec::new(); Check::ALL.len()],
            by_options: skip.to_vec(),
        }
    }

    fn index(c: Check) -> usize {
        Check::ALL
            .iter()
            .position(|&x| x == c)
            .expect("a row per check")
    }

    /// The row of `c`, or `None` when the options leave it out (nothing is recorded).
    fn row(&mut self, c: Check) -> Option<&mut CheckRow> {
        if self.by_options.contains(&c) {
            return None;
        }
        Some(&mut self.rows[Self::index(c)])
    }

    fn skipped_by_options(&self, c: Check) -> bool {
        self.by_options.contains(&c)
    }

    /// Records a measured value; `detail` describes it if it breaks the limit.
    fn measure(&mut self, c: Check, v: f64, detail: impl FnOnce() -> String) {
        let Some(r) = self.row(c) else { return };
        let worse = match (r.limit, r.measured) {
            (_, None) => true,
            (Limit::Positive, Some(m)) => v < m || v.is_nan(),
            (Limit::AtMost(_), Some(m)) => v > m || v.is_nan(),
        };
        let fails = !r.limit.holds(v);
        if worse || fails {
            let d = format!("{} (measured {v:.3e}, limit {})", detail(), r.limit);
            if fails {
                r.failures.push(d.clone());
            }
            if worse {
                r.measured = Some(v);
                r.worst = Some(d);
            }
        }
    }

    /// Compares `got` with the reference `want` by [`compare`]; `detail(i)` names entry i.
    fn compare(&mut self, c: Check, got: &[f64], want: &[f64], detail: impl Fn(usize) -> String) {
        let (e, i) = compare(got, want);
        let (g, w) = (
            got.get(i).copied().unwrap_or(f64::NAN),
            want.get(i).copied().unwrap_or(f64::NAN),
        );
        self.measure(c, e, || format!("{}: {g:.9e} vs {w:.9e}", detail(i)));
    }

    fn fail(&mut self, c: Check, detail: String) {
        let Some(r) = self.row(c) else { return };
        r.failures.push(detail.clone());
        r.worst = Some(detail);
        r.measured = Some(match r.limit {
            Limit::Positive => f64::NEG_INFINITY,
            Limit::AtMost(_) => f64::INFINITY,
        });
    }

    fn note(&mut self, c: Check, note: impl Into<String>) {
        let note = note.into();
        let Some(r) = self.row(c) else { return };
        if !r.notes.contains(&note) {
            r.notes.push(note);
        }
    }

    /// This case does not apply to the check, with the reason.
    fn skip(&mut self, c: Check, case: &CheckCase, why: impl Into<String>) {
        if self.skipped_by_options(c) {
            return;
        }
        let why = why.into();
        self.skips[Self::index(c)].push((format!("{case}: skipped: {why}"), why));
    }

    fn finish(mut self) -> Vec<CheckRow> {
        for (r, skips) in self.rows.iter_mut().zip(self.skips) {
            r.outcome = if self.by_options.contains(&r.check) {
                Outcome::Skipped("left out by CheckOptions::skip".into())
            } else if !r.failures.is_empty() {
                Outcome::Failed
            } else if r.measured.is_none() {
                Outcome::Skipped(
                    skips
                        .first()
                        .map_or("nothing to compare".into(), |(_, why)| why.clone()),
                )
            } else {
                Outcome::Passed
            };
            if r.measured.is_some() {
                // Checked in some cases only: say which were left out and why.
                r.notes.extend(skips.into_iter().map(|(full, _)| full));
            }
        }
        self.rows
    }
}

/// One model of the prior at its random states, with the candle answers computed once.
struct Ctx<'a> {
    model: &'a Model,
    delan: &'a Delan,
    registry: &'a Registry,
    case: CheckCase,
    props: Properties,
    n: usize,
    states: usize,
    q: Vec<f64>,
    qd: Vec<f64>,
    qdd: Vec<f64>,
    device: Device,
}

impl<'a> Ctx<'a> {
    fn new(
        model: &'a Model,
        registry: &'a Registry,
        case: CheckCase,
        states: usize,
        seed: u64,
    ) -> Result<Self> {
        let delan = model.as_delan().expect("the kit builds DeLaN models");
        let n = case.n_dof;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut draw = |s: f64| -> Vec<f64> {
            (0..states * n)
                .map(|_| rng.gen_range(-s..=s))
                .collect::<Vec<_>>()
        };
        let (q, qd, qdd) = (draw(2.5), draw(2.0), draw(3.0));
        Ok(Self {
            model,
            delan,
            registry,
            case,
            props: delan.prior().properties(),
            n,
            states,
            q,
            qd,
            qdd,
            device: model.params().device().clone(),
        })
    }

    fn t(&self, v: &[f64]) -> Result<Tensor> {
        Ok(Tensor::from_slice(
            v,
            (v.len() / self.n, self.n),
            &self.device,
        )?)
    }

    fn zeros(&self, rows: usize) -> Vec<f64> {
        vec![0.0; rows * self.n]
    }

    /// "case, state s (q [...], qd [...], qdd [...])".
    fn at(&self, s: usize) -> String {
        let r = s * self.n..(s + 1) * self.n;
        format!(
            "{}, state {s} (q {}, qd {}, qdd {})",
            self.case,
            fmt_vec(&self.q[r.clone()]),
            fmt_vec(&self.qd[r.clone()]),
            fmt_vec(&self.qdd[r])
        )
    }

    fn row<'v>(&self, v: &'v [f64], s: usize, width: usize) -> &'v [f64] {
        &v[s * width..(s + 1) * width]
    }

    /// The conservative torque H qdd + c + g at the rows given.
    fn conservative(&self, q: &[f64], qd: &[f64], qdd: &[f64]) -> Result<Vec<f64>> {
        host(
            &self
                .delan
                .forces(&self.t(q)?, &self.t(qd)?, &self.t(qdd)?)?
                .conservative()?,
        )
    }

    /// H at the rows given, n * n per row.
    fn mass(&self, q: &[f64], qd: &[f64]) -> Result<Vec<f64>> {
        host(&self.delan.mass_matrix_at(&self.t(q)?, &self.t(qd)?)?)
    }

    /// dH/dq_k at the states (q, qd) by central differences: [s][k][i n + j].
    fn mass_derivative(&self, qd: &[f64]) -> Result<Vec<f64>> {
        let n = self.n;
        let h = self.mass(&bump(&self.q, n, FD_STEP), &repeat(qd, n, 2 * n))?;
        Ok(central(&h, n, n * n, FD_STEP))
    }

    fn name(&self) -> &str {
        self.delan.prior().name()
    }
}
