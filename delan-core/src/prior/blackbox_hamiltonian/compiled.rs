//! The black-box Hamiltonian's compiled path for the real-time predictor: Newton's solve
//! for p and the torque terms on host f64, from the network's second-order jet the
//! predictor evaluates at each iterate ([`ScalarPrior::implicit_step`]).
//!
//! With v the network's view at x = ([features(q)], p), m = 2n directions (q, then p):
//!
//! ```text
//! dH/dq_k = jac[k],  dH/dp_k = jac[n + k] + c p_k,
//! H_pp[i, k] = hess[i, n + k] + c delta_ik,  H_pq[i, k] = hess[i, k]
//! ```
//!
//! and the terms are the candle prior's ([`super::BlackboxHamiltonianPrior`]): inertial
//! H_pp^-1 qdd, coriolis -H_pp^-1 H_pq qd, gravity dH/dq; M = H_pp^-1; M^-1 = H_pp. The
//! iteration is the candle prior's step for step (same start p_0 = qd, same stopping rule,
//! the same one extra step after it stops, the same final check), so both solve to the same
//! p and agree to rounding.
// Index loops over several equally long arrays read more plainly than zipped iterators here.
#![allow(clippy::needless_range_loop)]

use super::{nan_max, NAME};
use crate::cpu::linalg;
use crate::prior::{ImplicitStep, NetView, ScalarForces, ScalarInput, ScalarPrior};

/// The compiled terms and the Newton workspace (n x n factor, pivots, a right-hand side).
#[derive(Clone, Debug)]
pub(super) struct CompiledBlackboxHamiltonian {
    n: usize,
    /// c of the c/2 p^T p term.
    kinetic: f64,
    /// Most Newton steps before the final one.
    newton_steps: usize,
    /// The setting's tolerance, and the one in force (raised to 1000 epsilons of the
    /// predictor's precision, as the candle prior raises it for the model's dtype).
    setting: f64,
    tol: f64,
    /// Whether the current solve has taken its final step (the next call checks it).
    finished: bool,
    lu: Vec<f64>,
    perm: Vec<usize>,
    rhs: Vec<f64>,
}

impl CompiledBlackboxHamiltonian {
    pub(super) fn new(n: usize, kinetic: f64, newton_steps: usize, tolerance: f64) -> Self {
        Self {
            n,
            kinetic,
            newton_steps,
            setting: tolerance,
            tol: tolerance.max(1000.0 * f64::EPSILON),
            finished: false,
            lu: vec![0.0; n * n],
            perm: vec![0; n],
            rhs: vec![0.0; n],
        }
    }

    /// d2H / dp_i dx_k from the view (k < n: q_k; k >= n: p_(k-n)).
    #[inline(always)]
    fn hess(&self, v: &NetView<'_>, i: usize, k: usize) -> f64 {
        v.hess[(i * 2 * self.n + k) * v.stride]
    }

    /// dH/dp_i at the view's input p, the c p term included.
    #[inline(always)]
    fn dh_dp(&self, v: &NetView<'_>, p: &[f64], i: usize) -> f64 {
        v.jac[(self.n + i) * v.stride] + self.kinetic * p[i]
    }

    /// H_pp = d2H/dp2 at the view (the c I included) into `out`, n x n row-major.
    fn h_pp(&self, v: &NetView<'_>, out: &mut [f64]) {
        let n = self.n;
        for i in 0..n {
            for k in 0..n {
                let c = if i == k { self.kinetic } else { 0.0 };
                out[i * n + k] = self.hess(v, i, n + k) + c;
            }
        }
    }

    /// H_pp at the view into `self.lu`, factorised (LU with pivoting: H_pp need not be
    /// definite); the error names the matrix as the candle prior's does.
    fn factor_h_pp(&mut self, v: &NetView<'_>) -> Result<(), String> {
        let mut lu = std::mem::take(&mut self.lu);
        self.h_pp(v, &mut lu);
        self.lu = lu;
        linalg::lu(&mut self.lu, &mut self.perm, self.n)
            .map_err(|e| format!("{NAME}: d2H/dp2: {e}"))
    }

    /// H_pp^-1 b in place, with the factor of [`Self::factor_h_pp`].
    #[inline]
    fn solve(&self, b: &mut [f64]) {
        linalg::lu_solve(&self.lu, &self.perm, b, self.n);
    }

    /// H_pp^-1 rhs into rhs (the fields apart: the factor is read, rhs written).
    #[inline]
    fn solve_rhs(&mut self) {
        linalg::lu_solve(&self.lu, &self.perm, &mut self.rhs, self.n);
    }
}

impl ScalarPrior for CompiledBlackboxHamiltonian {
    fn boxed_clone(&self) -> Box<dyn ScalarPrior> {
        Box::new(self.clone())
    }

    fn set_epsilon(&mut self, epsilon: f64) {
        self.tol = self.setting.max(1000.0 * epsilon);
    }

    /// p_(k+1) = p_k - H_pp(q, p_k)^-1 (dH/dp(q, p_k) - qd) from p_0 = qd while the
    /// residual max_i |dH/dp - qd|_i / (1 + max_i |qd_i|) is above the tolerance and fewer
    /// than `newton_steps` steps were taken; then one more step, and the residual there
    /// must be within the tolerance.
    fn implicit_step(
        &mut self,
        x: &ScalarInput<'_>,
        iteration: usize,
        next: &mut [f64],
    ) -> ImplicitStep {
        let v = &x.networks[0];
        let (n, p) = (self.n, x.net_qd);
        if iteration == 0 {
            self.finished = false;
        }
        let scale = 1.0 + x.qd.iter().fold(0.0, |m, a| nan_max(m, a.abs()));
        let mut residual = 0.0;
        for i in 0..n {
            self.rhs[i] = self.dh_dp(v, p, i) - x.qd[i];
            residual = nan_max(residual, self.rhs[i].abs() / scale);
        }
        let converged = residual <= self.tol;
        let failed = |reason: String| ImplicitStep::Failed {
            what: "blackbox-hamiltonian: Newton's solve of dH/dp(q, p) = qd",
            reason,
        };
        if self.finished {
            if !converged {
                return failed(format!(
                    "no convergence after {iteration} steps: max |dH/dp - qd| / (1 + max |qd|) = \
                     {residual:e} > tolerance {:e} (d2H/dp2 near singular there, or qd outside \
                     the range of dH/dp(q, .)); raise newton_steps or kinetic",
                    self.tol
                ));
            }
            // forces() divides by H_pp at p*: a singular one is refused here, where the
            // query can still return an error.
            return match self.factor_h_pp(v) {
                Ok(()) => ImplicitStep::Done,
                Err(e) => failed(e),
            };
        }
        if let Err(e) = self.factor_h_pp(v) {
            return failed(e);
        }
        if iteration >= self.newton_steps || converged {
            self.finished = true;
        }
        self.solve_rhs();
        for i in 0..n {
            next[i] = p[i] - self.rhs[i];
        }
        ImplicitStep::Again
    }

    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        let v = &x.networks[0];
        let n = self.n;
        for i in 0..n {
            out.gravity[i] = v.jac[i * v.stride];
        }
        // implicit_step left the factor of H_pp at p* and refused a singular one;
        // factoring again keeps this call right whatever was called in between.
        if self.factor_h_pp(v).is_err() {
            out.coriolis.iter_mut().for_each(|c| *c = f64::NAN);
            out.inertial.iter_mut().for_each(|c| *c = f64::NAN);
            return;
        }
        for i in 0..n {
            self.rhs[i] = (0..n).map(|k| self.hess(v, i, k) * x.qd[k]).sum();
        }
        self.solve_rhs();
        for i in 0..n {
            out.coriolis[i] = -self.rhs[i];
        }
        if let Some(qdd) = x.qdd {
            out.inertial[..n].copy_from_slice(qdd);
            self.solve(&mut out.inertial[..n]);
        }
    }

    /// M = H_pp^-1, column by column.
    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]) {
        let n = self.n;
        if self.factor_h_pp(&x.networks[0]).is_err() {
            h[..n * n].iter_mut().for_each(|e| *e = f64::NAN);
            return;
        }
        let mut col = [0.0; 64];
        for j in 0..n {
            col[..n]
                .iter_mut()
                .enumerate()
                .for_each(|(i, e)| *e = if i == j { 1.0 } else { 0.0 });
            self.solve(&mut col[..n]);
            for i in 0..n {
                h[i * n + j] = col[i];
            }
        }
    }

    fn inverse_mass_matrix(&mut self, x: &ScalarInput<'_>, minv: &mut [f64]) -> bool {
        self.h_pp(&x.networks[0], minv);
        true
    }

    fn canonical(&self) -> bool {
        true
    }

    /// qdot_i = dH/dp_i = jac[n + i] + c p_i and dH/dq_k = jac[k], from the network's
    /// first-order jet at (q, p): no Newton solve, no Hessian rows.
    fn hamilton(&mut self, x: &ScalarInput<'_>, qdot: &mut [f64], dh_dq: &mut [f64]) {
        let v = &x.networks[0];
        for i in 0..self.n {
            qdot[i] = self.dh_dp(v, x.net_qd, i);
            dh_dq[i] = v.jac[i * v.stride];
        }
    }

    /// p is the Newton solution the (q, qd) pass left in `net_qd`.
    fn momentum(&mut self, x: &ScalarInput<'_>, p: &mut [f64]) {
        p[..self.n].copy_from_slice(&x.net_qd[..self.n]);
    }
}
