//! The compiled scalar path of a prior: what the real-time predictor calls for one sample,
//! in f64, with no allocation.
//!
//! The predictor evaluates the trunk, the heads and the networks itself (its fused kernels)
//! and hands the prior views of their outputs ([`HeadView`], [`NetView`]); the prior writes
//! the torque components into preallocated buffers ([`ScalarForces`]). [`ScalarMass`] is
//! the scalar form of the mass-matrix building blocks of [`crate::prior::mass`].
// Index loops over several equally long arrays read more plainly than zipped iterators here.
#![allow(clippy::needless_range_loop)]

use crate::prior::mass::{lower_indices, MassMatrixConfig};
use std::fmt::Debug;

/// A head's output for one sample: row 0 is the value, row 1 + k the derivative d/dq_k;
/// rows are `stride` apart and `size` long.
#[derive(Clone, Copy, Debug)]
pub struct HeadView<'a> {
    pub data: &'a [f64],
    pub stride: usize,
    pub size: usize,
}

impl HeadView<'_> {
    /// Output i.
    #[inline(always)]
    pub fn value(&self, i: usize) -> f64 {
        self.data[i]
    }

    /// d output_i / d q_k.
    #[inline(always)]
    pub fn jac(&self, k: usize, i: usize) -> f64 {
        self.data[(k + 1) * self.stride + i]
    }
}

/// A network's output for one sample: the value and, for second-order networks over
/// x = (q, qd) (m = 2n directions), `jac[k * stride + i] = d y_i / d x_k` and
/// `hess[(r * m + k) * stride + i] = d2 y_i / d qd_r d x_k`. In an inverse query, a network
/// with [`crate::prior::NetworkSpec::forces_hvp`] carries instead of `hess` (then empty)
/// only the Hessian-vector products `hvp[(r * 2) * stride + i] = (d2 y_i / d qd_r d qd) qdd`
/// and `hvp[(r * 2 + 1) * stride + i] = (d2 y_i / d qd_r d q) qd`.
#[derive(Clone, Copy, Debug)]
pub struct NetView<'a> {
    pub value: &'a [f64],
    pub jac: &'a [f64],
    pub hess: &'a [f64],
    pub hvp: &'a [f64],
    pub stride: usize,
}

/// The inputs of a compiled prior for one sample.
#[derive(Clone, Copy, Debug)]
pub struct ScalarInput<'a> {
    pub q: &'a [f64],
    pub qd: &'a [f64],
    /// The input the networks read in qd's slot, [features(q), net_qd]: qd itself, except
    /// for a prior that solves for it ([`ScalarPrior::implicit_step`]), where it is the
    /// current iterate (the black-box Hamiltonian's momentum p).
    pub net_qd: &'a [f64],
    /// `None` when only c, g and tau_nc at qdd = 0 are wanted (forward dynamics).
    pub qdd: Option<&'a [f64]>,
    pub heads: &'a [HeadView<'a>],
    pub networks: &'a [NetView<'a>],
}

impl<'a> ScalarInput<'a> {
    /// The first `heads` heads and `networks` networks (what a wrapped base prior reads).
    pub fn prefix(&self, heads: usize, networks: usize) -> ScalarInput<'a> {
        ScalarInput {
            heads: &self.heads[..heads],
            networks: &self.networks[..networks],
            ..*self
        }
    }
}

/// Preallocated outputs of [`ScalarPrior::forces`], each of n entries: the inertial term
/// (left untouched when `qdd` is `None`), c, g, and one buffer per non-conservative part.
#[derive(Clone, Debug)]
pub struct ScalarForces {
    pub inertial: Vec<f64>,
    pub coriolis: Vec<f64>,
    pub gravity: Vec<f64>,
    pub parts: Vec<Vec<f64>>,
}

impl ScalarForces {
    /// Zeroed buffers for `n` joints and `parts` non-conservative parts.
    pub fn new(n: usize, parts: usize) -> Self {
        Self {
            inertial: vec![0.0; n],
            coriolis: vec![0.0; n],
            gravity: vec![0.0; n],
            parts: vec![vec![0.0; n]; parts],
        }
    }
}

/// What [`ScalarPrior::implicit_step`] asks of the predictor.
#[derive(Clone, Debug, PartialEq)]
pub enum ImplicitStep {
    /// The networks' outputs are at the solution (or the prior solves nothing).
    Done,
    /// Evaluate the networks again at the iterate the prior wrote.
    Again,
    /// The solve failed: the predictor's query returns `Error::Numerical` with these.
    Failed { what: &'static str, reason: String },
}

/// A prior compiled for one-sample, allocation-free evaluation; built by
/// [`crate::prior::Prior::compile`] with the parameter values of that moment. Every method
/// must be allocation-free.
pub trait ScalarPrior: Send + Sync + Debug {
    /// A copy with its own workspace (predictors are cloned into snapshots).
    fn boxed_clone(&self) -> Box<dyn ScalarPrior>;

    /// The machine epsilon of the predictor's network arithmetic (f64 or f32), told once
    /// after [`crate::prior::Prior::compile`]: what a tolerance of an iterative solve may be
    /// scaled by. Default: ignored.
    fn set_epsilon(&mut self, _epsilon: f64) {}

    /// One step of a solve for the networks' qd-slot input, for a prior whose networks
    /// read a quantity the state fixes only implicitly (the black-box Hamiltonian's p with
    /// dH/dp(q, p) = qd). The predictor evaluates the networks at `x.net_qd` = qd, then
    /// calls this with `iteration` = 0, 1, ...: on [`ImplicitStep::Again`] it evaluates
    /// them at the iterate written into `next` (n entries) and calls again. Every
    /// query then reads the networks at the solution. Default: [`ImplicitStep::Done`] at
    /// once (networks at [features(q), qd]). Allocation-free but for the failure's message.
    fn implicit_step(
        &mut self,
        _x: &ScalarInput<'_>,
        _iteration: usize,
        _next: &mut [f64],
    ) -> ImplicitStep {
        ImplicitStep::Done
    }

    /// H qdd (if `qdd` is given), c, g and the non-conservative parts.
    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces);

    /// The mass matrix H at the state, n x n row-major.
    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]);

    /// A lower-triangular L with H = L L^T exactly, where the prior has one (skips a
    /// factorisation in forward dynamics); returns whether it wrote one.
    fn mass_factor(&mut self, _x: &ScalarInput<'_>, _l: &mut [f64]) -> bool {
        false
    }

    /// H^-1 at the state (n x n row-major), for a prior that parametrises the inverse mass
    /// matrix itself (see [`crate::prior::Prior::inverse_mass_matrix`]); returns whether it
    /// wrote one.
    fn inverse_mass_matrix(&mut self, _x: &ScalarInput<'_>, _minv: &mut [f64]) -> bool {
        false
    }

    /// V(q), where the prior has one.
    fn potential_energy(&mut self, _x: &ScalarInput<'_>) -> Option<f64> {
        None
    }

    /// Whether the prior models a Hamiltonian H(q, p) and answers [`ScalarPrior::hamilton`]
    /// and [`ScalarPrior::momentum`]. The predictor then evaluates its networks at
    /// `net_qd` = p with first derivatives only for a canonical query. Default: false.
    fn canonical(&self) -> bool {
        false
    }

    /// Hamilton's equations at (q, p), p in `x.net_qd`: writes qdot = dH/dp and dH/dq (the
    /// predictor forms pdot = tau - dH/dq). The heads are at q with their d/dq rows; the
    /// networks were evaluated at [features(q), p] with value and Jacobian over (q, p)
    /// only (`NetView::jac`; `hess` and `hvp` empty). Called only when
    /// [`ScalarPrior::canonical`] is true. Allocation-free.
    fn hamilton(&mut self, _x: &ScalarInput<'_>, _qdot: &mut [f64], _dh_dq: &mut [f64]) {
        unreachable!("hamilton() is called only for a prior whose canonical() is true")
    }

    /// The Legendre map p = dL/dqd at the state (q, qd), as the prior's (q, qd) queries
    /// solve it: called after the networks ran at the solved `net_qd` (for an implicit
    /// prior, its solution). Called only when [`ScalarPrior::canonical`] is true.
    fn momentum(&mut self, _x: &ScalarInput<'_>, _p: &mut [f64]) {
        unreachable!("momentum() is called only for a prior whose canonical() is true")
    }
}

impl Clone for Box<dyn ScalarPrior> {
    fn clone(&self) -> Self {
        self.boxed_clone()
    }
}

/// The scalar mass-matrix terms for one sample from the l_d, l_o heads (see
/// [`crate::prior::mass`] for the equations): only the n(n+1)/2 entries of L and dL/dq_k
/// are touched.
#[derive(Clone, Debug)]
pub struct ScalarMass {
    cfg: MassMatrixConfig,
    n: usize,
    /// (row, column) of each entry of l = [l_d, l_o]: the diagonal, then strictly lower.
    entries: Box<[(usize, usize)]>,
    /// L entries, dL/dt entries, z_e = qd_r u_c.
    l: Vec<f64>,
    dldt: Vec<f64>,
    z: Vec<f64>,
    /// u = L^T qd, v = dL/dt^T qd, w = L^T qdd.
    u: Vec<f64>,
    v: Vec<f64>,
    w: Vec<f64>,
}

impl ScalarMass {
    /// Workspace for `n` joints.
    pub fn new(cfg: MassMatrixConfig, n: usize) -> Self {
        let m = n * (n + 1) / 2;
        Self {
            cfg,
            n,
            entries: (0..n).map(|i| (i, i)).chain(lower_indices(n)).collect(),
            l: vec![0.0; m],
            dldt: vec![0.0; m],
            z: vec![0.0; m],
            u: vec![0.0; n],
            v: vec![0.0; n],
            w: vec![0.0; n],
        }
    }

    /// The parametrisation.
    pub fn config(&self) -> &MassMatrixConfig {
        &self.cfg
    }

    /// d l_e / d q_k from the two heads.
    #[inline(always)]
    fn dl(&self, ld: &HeadView<'_>, lo: &HeadView<'_>, k: usize, e: usize) -> f64 {
        if e < self.n {
            ld.jac(k, e)
        } else {
            lo.jac(k, e - self.n)
        }
    }

    /// Loads the entries of L = diag(l_d + offset) + lower(l_o).
    #[inline]
    pub fn load(&mut self, ld: &HeadView<'_>, lo: &HeadView<'_>) {
        let n = self.n;
        for i in 0..n {
            self.l[i] = ld.value(i) + self.cfg.diag_offset;
        }
        for e in n..self.l.len() {
            self.l[e] = lo.value(e - n);
        }
    }

    /// c = L (dL/dt^T qd) + dL/dt u - [qd^T dL/dq_k u]_k with u = L^T qd; needs
    /// [`ScalarMass::load`] first.
    #[inline]
    pub fn coriolis(&mut self, ld: &HeadView<'_>, lo: &HeadView<'_>, qd: &[f64], c: &mut [f64]) {
        let n = self.n;
        let me = self.l.len();
        self.u.iter_mut().for_each(|x| *x = 0.0);
        for (e, &(r, col)) in self.entries.iter().enumerate() {
            self.u[col] += self.l[e] * qd[r];
        }
        for e in 0..me {
            let (r, col) = self.entries[e];
            let mut acc = 0.0;
            for (k, qdk) in qd.iter().enumerate() {
                acc += self.dl(ld, lo, k, e) * *qdk;
            }
            self.dldt[e] = acc;
            self.z[e] = qd[r] * self.u[col];
        }
        for i in 0..n {
            self.v[i] = 0.0;
            c[i] = 0.0;
        }
        for (e, &(r, col)) in self.entries.iter().enumerate() {
            self.v[col] += self.dldt[e] * qd[r];
        }
        for (e, &(r, col)) in self.entries.iter().enumerate() {
            c[r] += self.l[e] * self.v[col] + self.dldt[e] * self.u[col];
        }
        for (k, ck) in c.iter_mut().enumerate() {
            let mut quad = 0.0;
            for e in 0..me {
                quad += self.dl(ld, lo, k, e) * self.z[e];
            }
            *ck -= quad;
        }
    }

    /// H qdd = L (L^T qdd) + eps qdd; needs [`ScalarMass::load`] first.
    #[inline]
    pub fn inertial(&mut self, qdd: &[f64], out: &mut [f64]) {
        for c in 0..self.n {
            self.w[c] = 0.0;
            out[c] = self.cfg.eps * qdd[c];
        }
        for (e, &(r, c)) in self.entries.iter().enumerate() {
            self.w[c] += self.l[e] * qdd[r];
        }
        for (e, &(r, c)) in self.entries.iter().enumerate() {
            out[r] += self.l[e] * self.w[c];
        }
    }

    /// The dense lower-triangular L (n x n row-major); needs [`ScalarMass::load`] first.
    pub fn dense_factor(&self, l: &mut [f64]) {
        let n = self.n;
        l[..n * n].iter_mut().for_each(|v| *v = 0.0);
        for (e, &(r, c)) in self.entries.iter().enumerate() {
            l[r * n + c] = self.l[e];
        }
    }

    /// H = L L^T + eps I (n x n row-major); needs [`ScalarMass::load`] first.
    pub fn mass_matrix(&self, h: &mut [f64]) {
        let n = self.n;
        let l = |r: usize, c: usize| -> f64 {
            if c > r {
                0.0
            } else if r == c {
                self.l[r]
            } else {
                // Strictly-lower entries are stored row by row: (r, c) at n + r(r-1)/2 + c.
                self.l[n + r * (r - 1) / 2 + c]
            }
        };
        for i in 0..n {
            for j in 0..=i {
                let mut acc = 0.0;
                for k in 0..=j {
                    acc += l(i, k) * l(j, k);
                }
                if i == j {
                    acc += self.cfg.eps;
                }
                h[i * n + j] = acc;
                h[j * n + i] = acc;
            }
        }
    }

    /// Kinetic energy T = 1/2 (|L^T qd|^2 + eps |qd|^2); needs [`ScalarMass::load`] first.
    pub fn kinetic_energy(&mut self, qd: &[f64]) -> f64 {
        self.u.iter_mut().for_each(|x| *x = 0.0);
        for (e, &(r, c)) in self.entries.iter().enumerate() {
            self.u[c] += self.l[e] * qd[r];
        }
        0.5 * (self.u.iter().map(|v| v * v).sum::<f64>()
            + self.cfg.eps * qd.iter().map(|v| v * v).sum::<f64>())
    }
}
