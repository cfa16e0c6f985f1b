//! Canonical queries of a Hamiltonian prior's compiled model, on the state (q, p) rather
//! than (q, qd): Hamilton's equations and the Legendre map between the two states.
//!
//! ```text
//! qdot = dH/dp (q, p),   pdot = tau - dH/dq (q, p),   p = dL/dqd (q, qd)
//! ```
//!
//! One pass of the heads and networks with first derivatives only answers Hamilton's
//! equations: the black-box Hamiltonian needs no Newton solve for p (its (q, qd) queries
//! do), the structured one no factorisation of M^-1. This is the public HNN's own state
//! (`jax_HNN_model.py`), on which its integrators run.
use super::build::Predictor;
use super::net::{run_heads_at_state, run_networks, run_networks_solved, with_views, Net, Pass};
use super::query::{check, check_len};
use crate::cpu::real::Real;
use crate::error::{Error, Result};

impl<T: Real> Predictor<T> {
    /// Whether the model is a DeLaN whose prior models H(q, p) (the `hamiltonian` and
    /// `blackbox-hamiltonian` priors), so that [`Predictor::hamilton`] and
    /// [`Predictor::momentum`] answer.
    pub fn is_canonical(&self) -> bool {
        matches!(&self.net, Net::Delan(d) if d.prior.canonical())
    }

    fn require_canonical(&self) -> Result<()> {
        if self.is_canonical() {
            return Ok(());
        }
        Err(Error::Config(format!(
            "{} has no Hamiltonian H(q, p): canonical (q, p) queries need a compiled \
             hamiltonian or blackbox-hamiltonian prior",
            match &self.net {
                Net::Delan(_) => "this prior",
                Net::Fallback(_) => "a prior without a compiled path",
                Net::Ffnn { .. } => "the FF-NN",
                Net::Baseline { .. } => "a baseline",
            }
        )))
    }

    /// Hamilton's equations at (q, p) under the torque tau: qdot = dH/dp and
    /// pdot = tau - dH/dq, all f64 whatever the network's precision. Allocation-free.
    pub fn hamilton(
        &mut self,
        q: &[f64],
        p: &[f64],
        tau: &[f64],
        qdot: &mut [f64],
        pdot: &mut [f64],
    ) -> Result<()> {
        self.require_canonical()?;
        let n = self.n;
        check("q", q, n)?;
        check("p", p, n)?;
        check("tau", tau, n)?;
        check_len("qdot", qdot.len(), n)?;
        check_len("pdot", pdot.len(), n)?;
        let kernel = self.kernel;
        let Net::Delan(d) = &mut self.net else {
            unreachable!("checked")
        };
        let s = &mut self.s;
        // p stands in qd's slot, and is the direction of the gradient pass.
        Self::load_state(s, q, Some(p), None);
        s.nv.copy_from_slice(p);
        run_heads_at_state(d, s, kernel);
        run_networks(d, s, kernel, true, Pass::Gradient);
        with_views(d, s, |prior, x, _| prior.hamilton(&x, qdot, pdot));
        for i in 0..n {
            pdot[i] = tau[i] - pdot[i];
        }
        Ok(())
    }

    /// The momentum p = dL/dqd at (q, qd), as the model's (q, qd) queries define it (the
    /// structured prior's M qd, the black-box one's Newton solution of dH/dp = qd), to
    /// start a canonical rollout from a measured state. Allocation-free.
    pub fn momentum(&mut self, q: &[f64], qd: &[f64], p: &mut [f64]) -> Result<()> {
        self.require_canonical()?;
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        check_len("p", p.len(), n)?;
        let kernel = self.kernel;
        let Net::Delan(d) = &mut self.net else {
            unreachable!("checked")
        };
        let s = &mut self.s;
        Self::load_state(s, q, Some(qd), None);
        run_heads_at_state(d, s, kernel);
        run_networks_solved(d, s, kernel, true, false)?;
        with_views(d, s, |prior, x, _| prior.momentum(&x, p));
        Ok(())
    }

    /// The velocity qd = dH/dp at (q, p), the inverse of [`Predictor::momentum`].
    pub fn velocity(&mut self, q: &[f64], p: &[f64], qd: &mut [f64]) -> Result<()> {
        // pdot is not wanted: tau = 0, pdot into the predictor's own buffer.
        let mut pdot = std::mem::take(&mut self.s.rhs);
        let zero = std::mem::take(&mut self.s.zero);
        let r = self.hamilton(q, p, &zero, qd, &mut pdot);
        (self.s.rhs, self.s.zero) = (pdot, zero);
        r
    }
}
