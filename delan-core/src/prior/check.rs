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

use crate::activation::Activation;
use crate::checkpoint;
use crate::error::{Error, Result};
use crate::features::Features;
use crate::model::{Delan, InverseDynamics, Model, ModelConfig, NetworkConfig};
use crate::params::Initializer;
use crate::predictor::{Predictor, Real};
use crate::prior::{PriorEntry, Properties, Registry};
use crate::train::{batch_loss, LossKind, Objective};
use candle_core::{DType, Device, Tensor};
use rand::{Rng, SeedableRng};
use std::fmt;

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

/// `mass-symmetric` and `mass-pd` at (q, qd).
fn check_mass(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    let h = ctx.mass(&ctx.q, &ctx.qd)?;
    let claimed = ctx.props.mass_matrix_pd;
    acc.note(Check::MassSymmetric, "H(q, qd) vs its transpose");
    let mut smallest = f64::INFINITY;
    for s in 0..ctx.states {
        let m = ctx.row(&h, s, n * n);
        let t: Vec<f64> = (0..n * n).map(|e| m[(e % n) * n + e / n]).collect();
        acc.compare(Check::MassSymmetric, m, &t, |e| {
            format!(
                "{}: H[{}][{}] vs H[{}][{}]",
                ctx.at(s),
                e / n,
                e % n,
                e % n,
                e / n
            )
        });
        let eig = nalgebra::DMatrix::from_row_slice(n, n, m)
            .symmetric_eigen()
            .eigenvalues
            .min();
        smallest = smallest.min(eig);
        if !claimed {
            continue;
        }
        let mut l = vec![0.0; n * n];
        match crate::linalg::cholesky(m, &mut l, n) {
            Ok(()) => acc.measure(Check::MassPositiveDefinite, eig, || {
                format!("{}: smallest eigenvalue of H", ctx.at(s))
            }),
            Err(e) => acc.fail(
                Check::MassPositiveDefinite,
                format!("{}: Cholesky of H = {}: {e}", ctx.at(s), fmt_vec(m)),
            ),
        }
    }
    if claimed {
        acc.note(
            Check::MassPositiveDefinite,
            "Cholesky of H(q, qd) and its smallest eigenvalue",
        );
    } else {
        acc.skip(
            Check::MassPositiveDefinite,
            &ctx.case,
            format!(
                "not claimed (Properties::mass_matrix_pd false; smallest eigenvalue seen {smallest:.3e})"
            ),
        );
    }
    Ok(())
}

/// `inertia-fd`: d tau / d qdd = H(q, qd).
fn check_inertia(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    // Exact for a torque affine in qdd whatever the step; a unit step keeps rounding small.
    let step = 1.0;
    let (q, qd, qdd) = (
        repeat(&ctx.q, n, 2 * n),
        repeat(&ctx.qd, n, 2 * n),
        bump(&ctx.qdd, n, step),
    );
    let tau = if ctx.props.affine_in_qdd {
        acc.note(
            Check::Inertia,
            "d tau/d qdd (central differences) vs mass_matrix_at(q, qd)",
        );
        host(
            &ctx.model
                .inverse(&ctx.t(&q)?, &ctx.t(&qd)?, &ctx.t(&qdd)?)?,
        )?
    } else {
        acc.note(
            Check::Inertia,
            "not affine in qdd: d(H qdd + c + g)/d qdd vs mass_matrix_at(q, qd)",
        );
        ctx.conservative(&q, &qd, &qdd)?
    };
    let d = central(&tau, n, n, step); // [s][k][i] = d tau_i / d qdd_k
    let h = ctx.mass(&ctx.q, &ctx.qd)?;
    for s in 0..ctx.states {
        let m = ctx.row(&h, s, n * n);
        // [k][i] = H[i][k]
        let want: Vec<f64> = (0..n * n).map(|e| m[(e % n) * n + e / n]).collect();
        acc.compare(Check::Inertia, ctx.row(&d, s, n * n), &want, |e| {
            format!(
                "{}: d tau[{}]/d qdd[{}] vs H[{}][{}]",
                ctx.at(s),
                e % n,
                e / n,
                e % n,
                e / n
            )
        });
    }
    Ok(())
}

/// `coriolis-fd`: c = dH/dt qd - 1/2 d/dq (qd^T H qd) with H(q) differenced.
fn check_coriolis(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    if !ctx.props.structural_decomposition {
        acc.skip(
            Check::Coriolis,
            &ctx.case,
            "no structural decomposition (its c is not the physical one); see velocity-jacobian-fd",
        );
        return Ok(());
    }
    let h = ctx.mass(&ctx.q, &ctx.qd)?;
    let h0 = ctx.mass(&ctx.q, &ctx.zeros(ctx.states))?;
    let (dep, _) = compare(&h, &h0);
    if dep > 1e-12 {
        acc.skip(
            Check::Coriolis,
            &ctx.case,
            format!("H depends on qd ({dep:.1e}): c is not determined by H(q)"),
        );
        return Ok(());
    }
    acc.note(
        Check::Coriolis,
        "c vs dH/dt qd - 1/2 d/dq(qd^T H qd), dH/dq by central differences of H(q)",
    );
    let dh = ctx.mass_derivative(&ctx.zeros(ctx.states))?; // [s][k][i n + j]
    let c = host(
        &ctx.delan
            .forces(&ctx.t(&ctx.q)?, &ctx.t(&ctx.qd)?, &ctx.t(&ctx.qdd)?)?
            .coriolis,
    )?;
    for s in 0..ctx.states {
        let qd = ctx.row(&ctx.qd, s, n);
        let dhs = ctx.row(&dh, s, n * n * n);
        let want: Vec<f64> = (0..n)
            .map(|i| {
                let mut v = 0.0;
                for k in 0..n {
                    for j in 0..n {
                        v += qd[k] * dhs[k * n * n + i * n + j] * qd[j];
                        v -= 0.5 * qd[k] * dhs[i * n * n + k * n + j] * qd[j];
                    }
                }
                v
            })
            .collect();
        acc.compare(Check::Coriolis, ctx.row(&c, s, n), &want, |i| {
            format!("{}: c[{i}] vs Euler-Lagrange of H(q)", ctx.at(s))
        });
    }
    Ok(())
}

/// `velocity-jacobian-fd`: for tau(q, qd, 0) = d/dt dL/dqd - dL/dq of any L(q, qd) with
/// H = d2L/dqd2, the symmetric part of d tau / d qd is sum_k qd_k dH/dq_k (the antisymmetric
/// part holds the gyroscopic terms). Checked on the conservative part H qdd + c + g.
fn check_velocity_jacobian(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    acc.note(
        Check::VelocityJacobian,
        "sym(d(c + g)/d qd) vs sum_k qd_k dH/dq_k, both by central differences",
    );
    let rows = 2 * n * ctx.states;
    let tau = ctx.conservative(
        &repeat(&ctx.q, n, 2 * n),
        &bump(&ctx.qd, n, FD_STEP),
        &ctx.zeros(rows),
    )?;
    let j = central(&tau, n, n, FD_STEP); // [s][k][i] = d tau_i / d qd_k
    let dh = ctx.mass_derivative(&ctx.qd)?;
    for s in 0..ctx.states {
        let qd = ctx.row(&ctx.qd, s, n);
        let js = ctx.row(&j, s, n * n);
        let dhs = ctx.row(&dh, s, n * n * n);
        let sym: Vec<f64> = (0..n * n)
            .map(|e| {
                let (i, k) = (e / n, e % n);
                0.5 * (js[k * n + i] + js[i * n + k])
            })
            .collect();
        let hdot: Vec<f64> = (0..n * n)
            .map(|e| (0..n).map(|k| qd[k] * dhs[k * n * n + e]).sum())
            .collect();
        acc.compare(Check::VelocityJacobian, &sym, &hdot, |e| {
            format!(
                "{}: sym(d tau/d qd)[{}][{}] vs dH/dt",
                ctx.at(s),
                e / n,
                e % n
            )
        });
    }
    Ok(())
}

/// `gravity-fd`: g = dV/dq where the prior has a potential; for a black-box Lagrangian
/// (no structural decomposition) g(q) = tau(q, 0, 0) = -dL/dq(q, 0) is a gradient, so its
/// Jacobian is symmetric.
fn check_gravity(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    let rows = 2 * n * ctx.states;
    let qb = bump(&ctx.q, n, FD_STEP);
    let dec = ctx
        .model
        .decompose(&ctx.t(&ctx.q)?, &ctx.t(&ctx.qd)?, &ctx.t(&ctx.qdd)?)?;
    if let Some(v) = ctx.delan.potential_energy(&ctx.t(&qb)?)? {
        acc.note(Check::Gravity, "g vs dV/dq, central differences of V(q)");
        let dv = central(&host(&v)?, n, 1, FD_STEP);
        let g = host(&dec.gravity)?;
        for s in 0..ctx.states {
            acc.compare(Check::Gravity, ctx.row(&g, s, n), ctx.row(&dv, s, n), |i| {
                format!("{}: g[{i}] vs dV/dq[{i}]", ctx.at(s))
            });
        }
    } else if !ctx.props.structural_decomposition {
        acc.note(
            Check::Gravity,
            "no V(q): dg/dq symmetric (g = tau(q,0,0) = -dL/dq(q,0) is a gradient)",
        );
        let z = ctx.zeros(rows);
        let g = host(&ctx.model.inverse(&ctx.t(&qb)?, &ctx.t(&z)?, &ctx.t(&z)?)?)?;
        let j = central(&g, n, n, FD_STEP); // [s][k][i] = dg_i / dq_k
        for s in 0..ctx.states {
            let js = ctx.row(&j, s, n * n);
            let t: Vec<f64> = (0..n * n).map(|e| js[(e % n) * n + e / n]).collect();
            acc.compare(Check::Gravity, js, &t, |e| {
                format!(
                    "{}: dg[{}]/dq[{}] vs dg[{}]/dq[{}]",
                    ctx.at(s),
                    e % n,
                    e / n,
                    e / n,
                    e % n
                )
            });
        }
    } else {
        acc.skip(
            Check::Gravity,
            &ctx.case,
            "no potential energy V(q): the gravity term has no independent reference",
        );
    }
    Ok(())
}

/// `decomposition`: the parts sum to the torque and carry the prior's names.
fn check_decomposition(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    let (q, qd, qdd) = (ctx.t(&ctx.q)?, ctx.t(&ctx.qd)?, ctx.t(&ctx.qdd)?);
    let dec = ctx.model.decompose(&q, &qd, &qdd)?;
    let tau = host(&ctx.model.inverse(&q, &qd, &qdd)?)?;
    let names: Vec<&str> = dec.non_conservative.iter().map(|(n, _)| *n).collect();
    let want_names = ctx.delan.prior().non_conservative();
    if names != want_names {
        acc.fail(
            Check::Decomposition,
            format!(
                "{}: non-conservative parts {names:?}, the prior declares {want_names:?}",
                ctx.case
            ),
        );
    }
    let torque = host(&dec.torque)?;
    let (inertial, coriolis, gravity) = (
        host(&dec.inertial)?,
        host(&dec.coriolis)?,
        host(&dec.gravity)?,
    );
    let parts = dec
        .non_conservative
        .iter()
        .map(|(_, t)| host(t))
        .collect::<Result<Vec<_>>>()?;
    for s in 0..ctx.states {
        acc.compare(
            Check::Decomposition,
            ctx.row(&torque, s, n),
            ctx.row(&tau, s, n),
            |i| format!("{}: decompose().torque[{i}] vs inverse", ctx.at(s)),
        );
    }
    if !ctx.props.structural_decomposition {
        acc.note(
            Check::Decomposition,
            "three-evaluation decomposition (sums to the torque only where H does not depend on qd): torque and part names",
        );
        return Ok(());
    }
    acc.note(
        Check::Decomposition,
        "H qdd + c + g + tau_nc vs inverse; g, c, H qdd vs three evaluations of H qdd + c + g",
    );
    let sum: Vec<f64> = (0..tau.len())
        .map(|i| {
            let nc: f64 = parts.iter().map(|p| p[i]).sum();
            inertial[i] + coriolis[i] + gravity[i] + nc
        })
        .collect();
    // The public code's definition on the conservative part: g = f(q,0,0),
    // c = f(q,qd,0) - g, H qdd = f(q,0,qdd) - g.
    let z = ctx.zeros(ctx.states);
    let g3 = ctx.conservative(&ctx.q, &z, &z)?;
    let c3 = ctx.conservative(&ctx.q, &ctx.qd, &z)?;
    let m3 = ctx.conservative(&ctx.q, &z, &ctx.qdd)?;
    let c3: Vec<f64> = c3.iter().zip(&g3).map(|(a, b)| a - b).collect();
    let m3: Vec<f64> = m3.iter().zip(&g3).map(|(a, b)| a - b).collect();
    for s in 0..ctx.states {
        for (what, got, want) in [
            ("H qdd + c + g + tau_nc vs inverse", &sum, &tau),
            ("g vs f(q, 0, 0)", &gravity, &g3),
            ("c vs f(q, qd, 0) - g", &coriolis, &c3),
            ("H qdd vs f(q, 0, qdd) - g", &inertial, &m3),
        ] {
            acc.compare(
                Check::Decomposition,
                ctx.row(got, s, n),
                ctx.row(want, s, n),
                |i| format!("{}: {what}, joint {i}", ctx.at(s)),
            );
        }
    }
    Ok(())
}

/// `weight-gradients-fd`: the training loss's autograd gradient against central
/// differences, for up to three entries of every parameter. The weights are restored
/// exactly afterwards.
fn check_weight_gradients(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (q, qd, qdd) = (ctx.t(&ctx.q)?, ctx.t(&ctx.qd)?, ctx.t(&ctx.qdd)?);
    // Targets within +-1 of the model's own torque: a loss of order one, so rounding in its
    // differences (eps |loss| / h) stays far below the tolerance whatever the torques' scale.
    let tau = host(&ctx.model.inverse(&q, &qd, &qdd)?)?;
    let target: Vec<f64> = tau.iter().map(|t| t + rng.gen_range(-1.0..=1.0)).collect();
    let batch = [q, qd, qdd, ctx.t(&target)?];
    let inv_var: Vec<f64> = (0..n).map(|j| [1.0, 0.5, 2.0][j % 3]).collect();
    let objective = Objective {
        loss: LossKind::Normalized,
        inv_var: Tensor::from_vec(inv_var, (1, n), &ctx.device)?,
        power_weight: 0.3,
    };
    acc.note(
        Check::WeightGradients,
        "backward() of the normalised loss with the power term vs central differences, 3 entries per parameter",
    );
    let loss =
        || -> Result<f64> { Ok(batch_loss(ctx.model, &batch, &objective)?.to_scalar::<f64>()?) };
    let grads = batch_loss(ctx.model, &batch, &objective)?.backward()?;
    for (name, var) in ctx.model.params().vars() {
        let base = host(var.as_tensor())?;
        let Some(g) = grads.get(var.as_tensor()) else {
            acc.fail(
                Check::WeightGradients,
                format!(
                    "{}: parameter '{name}' receives no gradient (the trainer refuses it)",
                    ctx.case
                ),
            );
            continue;
        };
        let g = host(g)?;
        let set = |w: &[f64]| -> Result<()> {
            Ok(var.set(&Tensor::from_slice(w, var.shape(), &ctx.device)?)?)
        };
        let mut w = base.clone();
        for idx in (0..base.len()).step_by((base.len() / 3).max(1)).take(3) {
            w[idx] = base[idx] + WEIGHT_STEP;
            set(&w)?;
            let lp = loss();
            w[idx] = base[idx] - WEIGHT_STEP;
            set(&w)?;
            let lm = loss();
            w[idx] = base[idx];
            set(&w)?;
            let fd = (lp? - lm?) / (2.0 * WEIGHT_STEP);
            let e = (fd - g[idx]).abs() / (1.0 + fd.abs());
            acc.measure(Check::WeightGradients, e, || {
                format!(
                    "{}: d loss/d {name}[{idx}]: backward {:.9e} vs central differences {fd:.9e}",
                    ctx.case, g[idx]
                )
            });
        }
    }
    Ok(())
}

/// Removes a directory when dropped.
struct TempDir(std::path::PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `save-reload`: a checkpoint reloaded through the registry gives the same configuration
/// and bit-identical weights and answers.
fn check_save_reload(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let dir = TempDir(std::env::temp_dir().join(format!(
        "delan-check-{}-{}-{}",
        ctx.name(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )));
    acc.note(
        Check::SaveReload,
        "checkpoint::save, checkpoint::load(registry): config, weights, tau, parts, H, V",
    );
    checkpoint::save(
        &dir.0,
        ctx.model,
        Default::default(),
        serde_json::Value::Null,
    )?;
    let back = checkpoint::load(&dir.0, ctx.registry)?.model;
    if back.config() != ctx.model.config() {
        acc.fail(
            Check::SaveReload,
            format!(
                "{}: reloaded configuration {:?} differs from {:?}",
                ctx.case,
                back.config(),
                ctx.model.config()
            ),
        );
    }
    // Max abs difference; 0 for identical bits (and +0 vs -0), infinite for a NaN.
    let abs = |a: &[f64], b: &[f64]| -> f64 {
        if a.len() != b.len() {
            return f64::INFINITY;
        }
        a.iter().zip(b).fold(0.0, |m, (x, y)| {
            let e = if x.to_bits() == y.to_bits() {
                0.0
            } else if x.is_nan() || y.is_nan() {
                f64::INFINITY
            } else {
                (x - y).abs()
            };
            m.max(e)
        })
    };
    let (w0, w1) = (ctx.model.params().snapshot()?, back.params().snapshot()?);
    for (name, t) in &w0 {
        let e = match w1.get(name) {
            Some(u) => abs(&host(t)?, &host(u)?),
            None => f64::INFINITY,
        };
        acc.measure(Check::SaveReload, e, || {
            format!("{}: weight '{name}' max abs difference", ctx.case)
        });
    }
    let d1 = back.as_delan().expect("a DeLaN reloads as one");
    let (q, qd, qdd) = (ctx.t(&ctx.q)?, ctx.t(&ctx.qd)?, ctx.t(&ctx.qdd)?);
    let (a, b) = (
        ctx.model.decompose(&q, &qd, &qdd)?,
        back.decompose(&q, &qd, &qdd)?,
    );
    let mut pairs = vec![
        ("torque", a.torque, b.torque),
        ("inertial", a.inertial, b.inertial),
        ("coriolis", a.coriolis, b.coriolis),
        ("gravity", a.gravity, b.gravity),
        (
            "mass matrix",
            ctx.delan.mass_matrix_at(&q, &qd)?,
            d1.mass_matrix_at(&q, &qd)?,
        ),
    ];
    for ((name, x), (_, y)) in a.non_conservative.into_iter().zip(b.non_conservative) {
        pairs.push((name, x, y));
    }
    if let (Some(x), Some(y)) = (ctx.delan.potential_energy(&q)?, d1.potential_energy(&q)?) {
        pairs.push(("V", x, y));
    }
    for (what, x, y) in pairs {
        let e = abs(&host(&y)?, &host(&x)?);
        acc.measure(Check::SaveReload, e, || {
            format!("{}: {what} max abs difference after reload", ctx.case)
        });
    }
    Ok(())
}

/// `compiled-f64` / `compiled-f32`: the real-time predictor against the candle model, at
/// every state: inverse, decompose, mass matrix, energies and forward dynamics.
fn check_compiled<T: Real>(ctx: &Ctx<'_>, acc: &mut Acc, c: Check) -> Result<()> {
    let n = ctx.n;
    let mut p = Predictor::<T>::new(ctx.model)?;
    if !p.is_realtime() {
        acc.skip(
            c,
            &ctx.case,
            "no compiled path (Prior::compile returns None): the predictor evaluates the candle code, not real-time",
        );
        return Ok(());
    }
    acc.note(
        c,
        if c == Check::CompiledF64 {
            "Predictor inverse, decompose, mass_matrix, energy, forward vs the candle model"
        } else {
            "as compiled-f64; forward by its backward error (candle tau at the compiled qdd)"
        },
    );
    let (q, qd, qdd) = (ctx.t(&ctx.q)?, ctx.t(&ctx.qd)?, ctx.t(&ctx.qdd)?);
    let m = ctx.model;
    let dec = m.decompose(&q, &qd, &qdd)?;
    let tau = host(&m.inverse(&q, &qd, &qdd)?)?;
    let parts = dec
        .non_conservative
        .iter()
        .map(|(name, t)| Ok((*name, host(t)?)))
        .collect::<Result<Vec<_>>>()?;
    let (inertial, coriolis, gravity) = (
        host(&dec.inertial)?,
        host(&dec.coriolis)?,
        host(&dec.gravity)?,
    );
    let h0 = host(&ctx.delan.mass_matrix(&q)?)?;
    let kinetic = host(&ctx.delan.kinetic_energy(&q, &qd)?)?;
    let potential = ctx
        .delan
        .potential_energy(&q)?
        .map(|v| host(&v))
        .transpose()?;
    // Forward dynamics where the prior has it and H (+ lambda I) factors (a black-box
    // Lagrangian's need not be positive definite).
    let forward = if ctx.props.affine_in_qdd {
        ctx.delan.forward(&q, &qd, &m.inverse(&q, &qd, &qdd)?).ok()
    } else {
        None
    }
    .map(|f| host(&f))
    .transpose()?;
    if ctx.props.affine_in_qdd && forward.is_none() {
        acc.note(
            c,
            format!("{}: forward dynamics not compared: the candle model's refuses (H not positive definite)", ctx.case),
        );
    }
    let to_t = |v: &[f64]| -> Vec<T> { v.iter().map(|x| T::from_f64(*x)).collect() };
    let to_f = |v: &[T]| -> Vec<f64> { v.iter().map(|x| x.to_f64()).collect() };
    let mut comps = p.components();
    let mut out = vec![T::ZERO; n];
    let mut hh = vec![T::ZERO; n * n];
    let mut forward_qdd = Vec::new();
    for s in 0..ctx.states {
        let (qs, qds, qdds) = (
            to_t(ctx.row(&ctx.q, s, n)),
            to_t(ctx.row(&ctx.qd, s, n)),
            to_t(ctx.row(&ctx.qdd, s, n)),
        );
        let cmp = |acc: &mut Acc, what: &str, got: &[T], want: &[f64]| {
            acc.compare(c, &to_f(got), want, |i| {
                format!("{}: {what}[{i}] compiled vs candle", ctx.at(s))
            });
        };
        p.inverse(&qs, &qds, &qdds, &mut out)?;
        cmp(acc, "inverse", &out, ctx.row(&tau, s, n));
        p.decompose(&qs, &qds, &qdds, &mut comps)?;
        cmp(acc, "inertial", &comps.inertial, ctx.row(&inertial, s, n));
        cmp(acc, "coriolis", &comps.coriolis, ctx.row(&coriolis, s, n));
        cmp(acc, "gravity", &comps.gravity, ctx.row(&gravity, s, n));
        for (j, (name, v)) in parts.iter().enumerate() {
            cmp(acc, name, &comps.parts[j], ctx.row(v, s, n));
        }
        p.mass_matrix(&qs, &mut hh)?;
        cmp(acc, "mass matrix (qd = 0)", &hh, ctx.row(&h0, s, n * n));
        let (t, v) = p.energy(&qs, &qds)?;
        cmp(acc, "kinetic energy", &[t], &kinetic[s..s + 1]);
        match (v, &potential) {
            (Some(v), Some(want)) => cmp(acc, "potential energy", &[v], &want[s..s + 1]),
            (None, None) => {}
            (got, want) => acc.fail(
                c,
                format!(
                    "{}: potential energy compiled {:?}, candle {:?}",
                    ctx.at(s),
                    got.map(Real::to_f64),
                    want.as_ref().map(|w| w[s])
                ),
            ),
        }
        if let Some(f) = &forward {
            p.forward(&qs, &qds, &to_t(ctx.row(&tau, s, n)), &mut out)?;
            if c == Check::CompiledF64 {
                cmp(acc, "forward qdd", &out, ctx.row(f, s, n));
            } else {
                forward_qdd.extend(to_f(&out));
            }
        }
    }
    if !forward_qdd.is_empty() {
        // f32: qdd = H^-1 (...) amplifies the f32 rounding of H by its condition number
        // (1e3 and more at random weights), so compare the backward error instead: the
        // candle torque at the compiled qdd against the torque it was given, which forward
        // dynamics with (H + lambda I) meets up to lambda qdd.
        let lambda = ctx.props.forward_regularisation;
        let back: Vec<f64> = host(&m.inverse(&q, &qd, &ctx.t(&forward_qdd)?)?)?
            .iter()
            .zip(&forward_qdd)
            .map(|(t, a)| t + lambda * a)
            .collect();
        for s in 0..ctx.states {
            acc.compare(c, ctx.row(&back, s, n), ctx.row(&tau, s, n), |i| {
                format!(
                    "{}: forward: candle tau(q, qd, compiled qdd)[{i}] + lambda qdd vs the tau given",
                    ctx.at(s)
                )
            });
        }
    }
    Ok(())
}
