//! The structured Hamiltonian prior of the public DeLaN code's HNN (`jax_HNN_model.py`):
//! the heads l_d, l_o parametrise the *inverse* mass matrix and a head V the potential,
//!
//! ```text
//! H(q, p) = 1/2 p^T M^-1(q) p + V(q),   M^-1 = L L^T + eps I,   L from l_d, l_o
//! qd = dH/dp = M^-1 p,                  pd = tau - dH/dq
//! ```
//!
//! Written in (q, qd, qdd), as every prior is (p = M qd, pd = M qdd + dM/dt qd), Hamilton's
//! equations give the torque with dM/dt qd = -M (dM^-1/dt) p and
//! 1/2 p^T dM^-1/dq_k p = p^T dL_k (L^T p):
//!
//! ```text
//! tau = M qdd  +  [-M (dL/dt u + L dL/dt^T p) + [p^T dL_k u]_k]  +  dV/dq
//!     = inertial + coriolis                                       + gravity,
//! u = L^T p,  dL/dt = sum_k qd_k dL/dq_k
//! ```
//!
//! the same decomposition as the Lagrangian L = 1/2 qd^T M qd - V. Forward dynamics needs no
//! solve (qdd = M^-1 (tau - c - g), [`Prior::inverse_mass_matrix`]); the inverse model
//! solves with M^-1 ([`crate::prior::mass::spd_solve`]), which is positive definite by
//! construction.
#![allow(clippy::needless_range_loop)]

use crate::cpu::linalg::{cholesky, cholesky_solve};
use crate::error::Result;
use crate::prior::energy::potential_head;
use crate::prior::mass::{self, matvec, matvec_t, spd_solve, MassMatrixConfig};
use crate::prior::scalar::{HeadView, ScalarForces, ScalarInput, ScalarPrior};
use crate::prior::{parse_config, to_config, Forces, HeadSpec, Prior, PriorEntry, PriorInput};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// Settings of the Hamiltonian prior: the parametrisation of M^-1 through its factor L.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HamiltonianConfig {
    /// M^-1 = L L^T + eps I with L's diagonal act(l_d + shift) + offset.
    pub inverse_mass: MassMatrixConfig,
}

impl HamiltonianConfig {
    /// The public HNN example's settings: L_ii = softplus(l_d) + 0.1, M^-1 = L L^T, a
    /// potential network of its own.
    pub const PUBLIC_HNN: HamiltonianConfig = HamiltonianConfig {
        inverse_mass: MassMatrixConfig {
            diag_shift: 0.0,
            ..MassMatrixConfig::PUBLIC_JAX
        },
    };
}

/// The structured Hamiltonian prior: heads l_d, l_o of M^-1 and V.
#[derive(Clone, Debug, PartialEq)]
pub struct HamiltonianPrior {
    pub inverse_mass: MassMatrixConfig,
}

/// The registry entry of [`HamiltonianPrior`].
pub const ENTRY: PriorEntry = PriorEntry {
    name: "hamiltonian",
    about: "the public code's structured HNN: H(q, p) = 1/2 p^T M^-1(q) p + V(q) with M^-1 = L L^T + eps I from heads l_d, l_o; forward dynamics without a solve",
    default_config: || to_config(&HamiltonianConfig::default()),
    build: |v, _| {
        let c: HamiltonianConfig = parse_config("hamiltonian", v)?;
        c.inverse_mass.validate()?;
        Ok(Box::new(HamiltonianPrior {
            inverse_mass: c.inverse_mass,
        }))
    },
};

impl HamiltonianPrior {
    /// M^-1 (b, n, n) and the factor's derivatives.
    fn inverse(&self, x: &PriorInput<'_>) -> Result<(mass::Factor, Tensor)> {
        let f = mass::factor(&self.inverse_mass, &x.heads[0], &x.heads[1])?;
        let minv = mass::mass_matrix(&self.inverse_mass, &f.l)?;
        Ok((f, minv))
    }
}

impl Prior for HamiltonianPrior {
    fn name(&self) -> &str {
        "hamiltonian"
    }

    fn config(&self) -> serde_json::Value {
        to_config(&HamiltonianConfig {
            inverse_mass: self.inverse_mass,
        })
    }

    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        let [ld, lo] = self.inverse_mass.heads(n);
        vec![ld, lo, potential_head(self.inverse_mass.separate_gravity)]
    }

    fn forces(&self, x: &PriorInput<'_>) -> Result<Forces> {
        let (f, minv) = self.inverse(x)?;
        // One solve for p = M qd and M qdd.
        let pq = spd_solve(
            &minv,
            &Tensor::stack(&[x.qd, x.qdd], 2)?,
            "hamiltonian prior: M",
        )?;
        let p = pq.narrow(2, 0, 1)?.squeeze(2)?;
        let inertial = pq.narrow(2, 1, 1)?.squeeze(2)?;
        let l = &f.l;
        let u = matvec_t(l, &p)?; // L^T p
        let ldot = mass::factor_rate(&f, x.qd)?;
        // dM^-1/dt p = dL/dt u + L (dL/dt^T p)  (the constant eps I has no derivative).
        let w = (matvec(&ldot, &u)? + matvec(l, &matvec_t(&ldot, &p)?)?)?;
        let mw = spd_solve(&minv, &w, "hamiltonian prior: M")?;
        // 1/2 p^T dM^-1/dq_k p = [p^T dL_k u]_k.
        let quad = mass::factor_quadratic(&f, &p, &u)?;
        Ok(Forces {
            inertial,
            coriolis: (quad - mw)?,
            gravity: mass::gravity_from_potential(&x.heads[2])?,
            non_conservative: Vec::new(),
        })
    }

    fn mass_matrix(&self, x: &PriorInput<'_>) -> Result<Tensor> {
        let (_, minv) = self.inverse(x)?;
        let (b, n, _) = minv.dims3()?;
        let eye = Tensor::eye(n, minv.dtype(), minv.device())?
            .unsqueeze(0)?
            .broadcast_as((b, n, n))?
            .contiguous()?;
        spd_solve(&minv, &eye, "hamiltonian prior: M")
    }

    fn inverse_mass_matrix(&self, x: &PriorInput<'_>) -> Result<Option<Tensor>> {
        Ok(Some(self.inverse(x)?.1))
    }

    fn potential_energy(&self, x: &PriorInput<'_>) -> Result<Option<Tensor>> {
        Ok(Some(x.heads[2].value.clone()))
    }

    fn compile(&self, n_dof: usize) -> Result<Option<Box<dyn ScalarPrior>>> {
        Ok(Some(Box::new(CompiledHamiltonian::new(
            self.inverse_mass,
            n_dof,
        ))))
    }
}

/// The scalar path of [`HamiltonianPrior`] for one sample, dense n x n, allocation-free:
/// the same equations as its candle forces, with one Cholesky factorisation of M^-1.
#[derive(Clone, Debug)]
pub struct CompiledHamiltonian {
    cfg: MassMatrixConfig,
    n: usize,
    /// L, dL/dq_k (n of n x n), dL/dt, M^-1 and its Cholesky factor C (C C^T = M^-1).
    l: Vec<f64>,
    dl: Vec<f64>,
    ldot: Vec<f64>,
    minv: Vec<f64>,
    chol: Vec<f64>,
    p: Vec<f64>,
    u: Vec<f64>,
    w: Vec<f64>,
    t: Vec<f64>,
}

impl CompiledHamiltonian {
    /// Workspace for `n` joints.
    pub fn new(cfg: MassMatrixConfig, n: usize) -> Self {
        Self {
            cfg,
            n,
            l: vec![0.0; n * n],
            dl: vec![0.0; n * n * n],
            ldot: vec![0.0; n * n],
            minv: vec![0.0; n * n],
            chol: vec![0.0; n * n],
            p: vec![0.0; n],
            u: vec![0.0; n],
            w: vec![0.0; n],
            t: vec![0.0; n],
        }
    }

    /// L, dL/dq_k and M^-1 = L L^T + eps I from the heads; with `factor`, also C.
    fn load(&mut self, ld: &HeadView<'_>, lo: &HeadView<'_>, factor: bool) {
        let n = self.n;
        self.l.iter_mut().for_each(|v| *v = 0.0);
        self.dl.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            self.l[i * n + i] = ld.value(i) + self.cfg.diag_offset;
            for k in 0..n {
                self.dl[(k * n + i) * n + i] = ld.jac(k, i);
            }
        }
        for (e, (r, c)) in mass::lower_indices(n).enumerate() {
            self.l[r * n + c] = lo.value(e);
            for k in 0..n {
                self.dl[(k * n + r) * n + c] = lo.jac(k, e);
            }
        }
        for i in 0..n {
            for j in 0..=i {
                let mut s: f64 = (0..=j).map(|k| self.l[i * n + k] * self.l[j * n + k]).sum();
                if i == j {
                    s += self.cfg.eps;
                }
                self.minv[i * n + j] = s;
                self.minv[j * n + i] = s;
            }
        }
        if factor {
            // Positive definite by construction (diagonal of L > 0 or eps > 0); a
            // non-finite head value leaves NaN, which the predictor's finiteness check sees.
            if cholesky(&self.minv, &mut self.chol, n).is_err() {
                self.chol.iter_mut().for_each(|v| *v = f64::NAN);
            }
        }
    }

    /// x <- M x = (M^-1)^-1 x.
    fn solve(&self, x: &mut [f64]) {
        cholesky_solve(&self.chol, x, self.n);
    }
}

impl ScalarPrior for CompiledHamiltonian {
    fn boxed_clone(&self) -> Box<dyn ScalarPrior> {
        Box::new(self.clone())
    }

    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        let n = self.n;
        self.load(&x.heads[0], &x.heads[1], true);
        self.p.copy_from_slice(x.qd);
        let mut p = std::mem::take(&mut self.p);
        self.solve(&mut p);
        for c in 0..n {
            self.u[c] = (c..n).map(|r| self.l[r * n + c] * p[r]).sum();
        }
        for i in 0..n {
            for j in 0..n {
                self.ldot[i * n + j] = (0..n).map(|k| x.qd[k] * self.dl[(k * n + i) * n + j]).sum();
            }
        }
        // t = dL/dt^T p, w = dL/dt u + L t.
        for c in 0..n {
            self.t[c] = (0..n).map(|r| self.ldot[r * n + c] * p[r]).sum();
        }
        for i in 0..n {
            self.w[i] = (0..n)
                .map(|j| self.ldot[i * n + j] * self.u[j] + self.l[i * n + j] * self.t[j])
                .sum();
        }
        let mut w = std::mem::take(&mut self.w);
        self.solve(&mut w);
        for k in 0..n {
            let mut z = 0.0;
            for i in 0..n {
                for j in 0..n {
                    z += p[i] * self.dl[(k * n + i) * n + j] * self.u[j];
                }
            }
            out.coriolis[k] = z - w[k];
            out.gravity[k] = x.heads[2].jac(k, 0);
        }
        if let Some(qdd) = x.qdd {
            out.inertial.copy_from_slice(qdd);
            self.solve(&mut out.inertial);
        }
        (self.p, self.w) = (p, w);
    }

    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]) {
        let n = self.n;
        self.load(&x.heads[0], &x.heads[1], true);
        let mut col = std::mem::take(&mut self.t);
        for j in 0..n {
            col.iter_mut()
                .enumerate()
                .for_each(|(i, v)| *v = (i == j) as u8 as f64);
            self.solve(&mut col);
            for i in 0..n {
                h[i * n + j] = col[i];
            }
        }
        self.t = col;
    }

    fn inverse_mass_matrix(&mut self, x: &ScalarInput<'_>, minv: &mut [f64]) -> bool {
        self.load(&x.heads[0], &x.heads[1], false);
        minv.copy_from_slice(&self.minv);
        true
    }

    fn potential_energy(&mut self, x: &ScalarInput<'_>) -> Option<f64> {
        Some(x.heads[2].value(0))
    }

    fn canonical(&self) -> bool {
        true
    }

    /// qdot = M^-1 p and dH/dq_k = p^T dL_k u + dV/dq_k, u = L^T p: one product with M^-1,
    /// no factorisation (the (q, qd) form needs two solves with M).
    fn hamilton(&mut self, x: &ScalarInput<'_>, qdot: &mut [f64], dh_dq: &mut [f64]) {
        let n = self.n;
        self.load(&x.heads[0], &x.heads[1], false);
        let p = x.net_qd;
        for i in 0..n {
            qdot[i] = (0..n).map(|j| self.minv[i * n + j] * p[j]).sum();
        }
        for c in 0..n {
            self.u[c] = (c..n).map(|r| self.l[r * n + c] * p[r]).sum();
        }
        for k in 0..n {
            let mut z = 0.0;
            for i in 0..n {
                for j in 0..n {
                    z += p[i] * self.dl[(k * n + i) * n + j] * self.u[j];
                }
            }
            dh_dq[k] = z + x.heads[2].jac(k, 0);
        }
    }

    /// p = M qd, by the Cholesky factor of M^-1.
    fn momentum(&mut self, x: &ScalarInput<'_>, p: &mut [f64]) {
        self.load(&x.heads[0], &x.heads[1], true);
        p[..self.n].copy_from_slice(&x.qd[..self.n]);
        self.solve(&mut p[..self.n]);
    }
}
