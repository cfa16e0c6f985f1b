//! The queries of a compiled model at one state, none allocating on the real-time path:
//! inverse dynamics, the torque decomposition, the mass matrix, forward dynamics and the
//! energies.
// Index loops over several equally long arrays read more plainly than zipped iterators here.
#![allow(clippy::needless_range_loop)]

use super::build::{Components, Predictor};
use super::net::{run_heads_at_state, run_networks_solved, widen, with_views, Net, Scratch};
use crate::cpu::linalg;
use crate::cpu::real::Real;
use crate::error::{Error, Result};
use crate::model::InverseDynamics;
use crate::prior::ScalarInput;
use candle_core::{DType, Tensor};

/// An output (or input) slice must hold exactly `n` values.
pub(super) fn check_len(name: &'static str, len: usize, n: usize) -> Result<()> {
    if len != n {
        return Err(Error::Length {
            name,
            expected: n,
            got: len,
        });
    }
    Ok(())
}

/// An input slice must hold exactly `n` finite values.
pub(super) fn check<T: Real>(name: &'static str, v: &[T], n: usize) -> Result<()> {
    check_len(name, v.len(), n)?;
    if let Some(index) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::NonFinite { name, index });
    }
    Ok(())
}

/// The lengths and finiteness of a forward call's arguments.
fn check_forward_input<T: Real>(n: usize, q: &[T], qd: &[T], tau: &[T], qdd: &[T]) -> Result<()> {
    check("q", q, n)?;
    check("qd", qd, n)?;
    check("tau", tau, n)?;
    check_len("qdd", qdd.len(), n)
}

impl<T: Real> Predictor<T> {
    /// Widens the state (in T, or f64 for [`Predictor::forward_f64`]) into the f64 scratch.
    #[inline(always)]
    pub(super) fn load_state<U: Real>(
        s: &mut Scratch<T>,
        q: &[U],
        qd: Option<&[U]>,
        qdd: Option<&[U]>,
    ) {
        widen(q, &mut s.q);
        match qd {
            Some(v) => widen(v, &mut s.qd),
            None => s.qd.iter_mut().for_each(|x| *x = 0.0),
        }
        match qdd {
            Some(v) => widen(v, &mut s.qdd),
            None => s.qdd.iter_mut().for_each(|x| *x = 0.0),
        }
    }

    /// Heads and networks at the loaded state, then the prior's forces (with the inertial
    /// term when `with_qdd`); an error where a compiled prior's implicit solve failed.
    #[inline]
    fn delan_forces(&mut self, with_qdd: bool) -> Result<()> {
        let Net::Delan(d) = &mut self.net else {
            unreachable!("delan only")
        };
        let s = &mut self.s;
        run_heads_at_state(d, s, self.kernel);
        run_networks_solved(d, s, self.kernel, !with_qdd, with_qdd)?;
        let s = &mut self.s;
        with_views(d, s, |prior, x, forces| {
            let x = ScalarInput {
                qdd: if with_qdd { x.qdd } else { None },
                ..x
            };
            prior.forces(&x, forces)
        });
        Ok(())
    }

    /// The FF-NN on [q, qd, x] into `y`: x = qdd, y = tau for the inverse FF-NN; x = tau,
    /// y = qdd for the forward one.
    fn ffnn<U: Real>(&mut self, q: &[U], qd: &[U], x: &[U], y: &mut [U]) {
        let Net::Ffnn { layers, .. } = &self.net else {
            unreachable!("ffnn only")
        };
        let n = self.n;
        let s = &mut self.s;
        for (i, v) in q.iter().chain(qd).chain(x).enumerate() {
            s.a[i] = T::from_f64(v.to_f64());
        }
        let (mut src, mut dst) = (&mut s.a, &mut s.b);
        let mut x_stride = 3 * n;
        let (va, vd) = (&mut s.va, &mut s.vd);
        for layer in layers {
            layer.apply(src, x_stride, 1, dst, self.kernel, va, vd);
            x_stride = layer.stride;
            std::mem::swap(&mut src, &mut dst);
        }
        for (o, v) in y.iter_mut().zip(&src[..n]) {
            *o = U::from_f64(v.to_f64());
        }
    }

    /// The candle model at batch 1 (the fallback path).
    fn candle_row<U: Real>(v: &[U], dtype: DType) -> Result<Tensor> {
        let x: Vec<f64> = v.iter().map(|x| x.to_f64()).collect();
        Ok(Tensor::from_vec(x, (1, v.len()), &candle_core::Device::Cpu)?.to_dtype(dtype)?)
    }

    fn candle_host<U: Real>(t: &Tensor, out: &mut [U]) -> Result<()> {
        let v: Vec<f64> = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
        for (o, x) in out.iter_mut().zip(v) {
            *o = U::from_f64(x);
        }
        Ok(())
    }

    /// Inverse dynamics tau = f^-1(q, qd, qdd). Errors on wrong lengths or non-finite input.
    pub fn inverse(&mut self, q: &[T], qd: &[T], qdd: &[T], tau: &mut [T]) -> Result<()> {
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        check("qdd", qdd, n)?;
        check_len("tau", tau.len(), n)?;
        match &self.net {
            Net::Ffnn { forward: true, .. } => {
                return Err(Error::Config(
                    "a forward FF-NN (ffnn-forward) maps (q, qd, tau) to qdd: it has no \
                     inverse dynamics; call forward"
                        .into(),
                ))
            }
            Net::Ffnn { .. } => {
                self.ffnn(q, qd, qdd, tau);
                return Ok(());
            }
            Net::Fallback(m) => {
                let dt = m.params().dtype();
                let t = m.inverse(
                    &Self::candle_row(q, dt)?,
                    &Self::candle_row(qd, dt)?,
                    &Self::candle_row(qdd, dt)?,
                )?;
                return Self::candle_host(&t, tau);
            }
            Net::Baseline { .. } | Net::Delan(_) => {}
        }
        if let Net::Baseline { model, x, y } = &mut self.net {
            widen(q, &mut x[..n]);
            widen(qd, &mut x[n..2 * n]);
            widen(qdd, &mut x[2 * n..]);
            model.predict(x, y);
            for (t, v) in tau.iter_mut().zip(y.iter()) {
                *t = T::from_f64(*v);
            }
            return Ok(());
        }
        Self::load_state(&mut self.s, q, Some(qd), Some(qdd));
        self.delan_forces(true)?;
        let f = &self.s.forces;
        match T::as_f64_mut(tau) {
            Some(t) => {
                for i in 0..n {
                    t[i] = f.inertial[i] + f.coriolis[i] + f.gravity[i];
                }
                for p in &f.parts {
                    for i in 0..n {
                        t[i] += p[i];
                    }
                }
            }
            None => {
                for i in 0..n {
                    let mut v = f.inertial[i] + f.coriolis[i] + f.gravity[i];
                    for p in &f.parts {
                        v += p[i];
                    }
                    tau[i] = T::from_f64(v);
                }
            }
        }
        Ok(())
    }

    /// The decomposition H qdd, c, g and tau_nc with its parts (for the FF-NN, and for a
    /// prior without a structural decomposition, by the public code's three evaluations:
    /// g = f(q,0,0), c = f(q,qd,0) - g, H qdd = f(q,0,qdd) - g).
    pub fn decompose(
        &mut self,
        q: &[T],
        qd: &[T],
        qdd: &[T],
        out: &mut Components<T>,
    ) -> Result<()> {
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        check("qdd", qdd, n)?;
        for v in [&out.inertial, &out.coriolis, &out.gravity] {
            check_len("components", v.len(), n)?;
        }
        let k = self.parts.len();
        check_len("components.parts", out.parts.len(), k)?;
        check_len(
            "components.non_conservative_total",
            out.non_conservative_total.len(),
            if k > 0 { n } else { 0 },
        )?;
        for p in &out.parts {
            check_len("components.parts", p.len(), n)?;
        }
        if let Net::Baseline { model, .. } = &self.net {
            return Err(Error::NoDecomposition {
                kind: model.kind().to_string(),
                what: "torque decomposition (inertial, Coriolis, gravity)",
            });
        }
        let structural = match &self.net {
            Net::Delan(d) => d.props.structural_decomposition,
            Net::Fallback(m) => m
                .as_delan()
                .is_none_or(|d| d.prior().properties().structural_decomposition),
            Net::Ffnn { .. } | Net::Baseline { .. } => false,
        };
        if let Net::Fallback(m) = &self.net {
            let dt = m.params().dtype();
            let d = m.decompose(
                &Self::candle_row(q, dt)?,
                &Self::candle_row(qd, dt)?,
                &Self::candle_row(qdd, dt)?,
            )?;
            Self::candle_host(&d.inertial, &mut out.inertial)?;
            Self::candle_host(&d.coriolis, &mut out.coriolis)?;
            Self::candle_host(&d.gravity, &mut out.gravity)?;
            out.non_conservative_total
                .iter_mut()
                .for_each(|v| *v = T::ZERO);
            for (j, (_, t)) in d.non_conservative.iter().enumerate() {
                Self::candle_host(t, &mut out.parts[j])?;
                for i in 0..n {
                    out.non_conservative_total[i] += out.parts[j][i];
                }
            }
            return Ok(());
        }
        if !structural {
            let (mut g, mut c, mut m) = (
                std::mem::take(&mut self.s.t1),
                std::mem::take(&mut self.s.t2),
                std::mem::take(&mut self.s.t3),
            );
            let r = self.three_evaluations(q, qd, qdd, &mut g, &mut c, &mut m);
            if r.is_ok() {
                out.gravity.copy_from_slice(&g);
                for i in 0..n {
                    out.coriolis[i] = c[i] - g[i];
                    out.inertial[i] = m[i] - g[i];
                }
            }
            (self.s.t1, self.s.t2, self.s.t3) = (g, c, m);
            r?;
            if let Net::Delan(_) = &self.net {
                Self::load_state(&mut self.s, q, Some(qd), Some(qdd));
                self.delan_forces(true)?;
                self.write_parts(out);
            }
            return Ok(());
        }
        Self::load_state(&mut self.s, q, Some(qd), Some(qdd));
        self.delan_forces(true)?;
        let f = &self.s.forces;
        for i in 0..n {
            out.inertial[i] = T::from_f64(f.inertial[i]);
            out.coriolis[i] = T::from_f64(f.coriolis[i]);
            out.gravity[i] = T::from_f64(f.gravity[i]);
        }
        self.write_parts(out);
        Ok(())
    }

    /// The non-conservative parts of the last forces into `out`.
    fn write_parts(&self, out: &mut Components<T>) {
        let f = &self.s.forces;
        let n = self.n;
        if f.parts.is_empty() {
            return;
        }
        for i in 0..n {
            let mut total = 0.0;
            for (j, p) in f.parts.iter().enumerate() {
                out.parts[j][i] = T::from_f64(p[i]);
                total += p[i];
            }
            out.non_conservative_total[i] = T::from_f64(total);
        }
    }

    /// f(q,0,0), f(q,qd,0), f(q,0,qdd) into g, c, m (no allocation).
    fn three_evaluations(
        &mut self,
        q: &[T],
        qd: &[T],
        qdd: &[T],
        g: &mut [T],
        c: &mut [T],
        m: &mut [T],
    ) -> Result<()> {
        let z = std::mem::take(&mut self.s.zero_t);
        let r = self
            .inverse(q, &z, &z, g)
            .and_then(|_| self.inverse(q, qd, &z, c))
            .and_then(|_| self.inverse(q, &z, qdd, m));
        self.s.zero_t = z;
        r
    }

    fn require_lagrangian(&self) -> Result<()> {
        match &self.net {
            Net::Delan(_) | Net::Fallback(_) => Ok(()),
            Net::Baseline { model, .. } => Err(Error::NoDecomposition {
                kind: model.kind().to_string(),
                what: "mass matrix, forward model or energy",
            }),
            Net::Ffnn { .. } => Err(Error::Config(
                "the FF-NN has no mass matrix or forward model".into(),
            )),
        }
    }

    /// The mass matrix H at (q, qd = 0) into `h` (n x n, row-major).
    pub fn mass_matrix(&mut self, q: &[T], h: &mut [T]) -> Result<()> {
        self.require_lagrangian()?;
        let n = self.n;
        check("q", q, n)?;
        check_len("h", h.len(), n * n)?;
        if let Net::Fallback(m) = &self.net {
            let d = m.as_delan().expect("fallback is a DeLaN");
            let hh = d.mass_matrix(&Self::candle_row(q, m.params().dtype())?)?;
            return Self::candle_host(&hh, h);
        }
        Self::load_state(&mut self.s, q, None, None);
        self.fill_mass_matrix()?;
        for (d, s) in h.iter_mut().zip(&self.s.h) {
            *d = T::from_f64(*s);
        }
        Ok(())
    }

    /// H at the loaded state into `s.h` (heads and networks evaluated here).
    fn fill_mass_matrix(&mut self) -> Result<()> {
        let Net::Delan(d) = &mut self.net else {
            unreachable!("delan only")
        };
        let s = &mut self.s;
        run_heads_at_state(d, s, self.kernel);
        run_networks_solved(d, s, self.kernel, true, false)?;
        let mut h = std::mem::take(&mut s.h);
        with_views(d, s, |prior, x, _| prior.mass_matrix(&x, &mut h));
        s.h = h;
        Ok(())
    }

    /// Forward dynamics qdd = (H + lambda I)^-1 (tau - c - g - tau_nc): two triangular
    /// solves with the Cholesky factor of H (the network's own L when the prior has it).
    /// A forward FF-NN answers its network, qdd = f(q, qd, tau).
    pub fn forward(&mut self, q: &[T], qd: &[T], tau: &[T], qdd: &mut [T]) -> Result<()> {
        self.forward_any(q, qd, tau, qdd)
    }

    /// [`Predictor::forward`] on an f64 state whatever the network's precision T: the
    /// state and the prior's terms are f64 inside the predictor in any case, so an f32
    /// network integrated in f64 (a rollout) needs no conversion buffers of its own.
    pub fn forward_f64(
        &mut self,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> Result<()> {
        self.forward_any(q, qd, tau, qdd)
    }

    /// Forward dynamics with the state and the result in U (T, or f64).
    fn forward_any<U: Real>(&mut self, q: &[U], qd: &[U], tau: &[U], qdd: &mut [U]) -> Result<()> {
        let n = self.n;
        if let Net::Ffnn { forward: true, .. } = &self.net {
            check_forward_input(n, q, qd, tau, qdd)?;
            self.ffnn(q, qd, tau, qdd);
            return Ok(());
        }
        self.require_lagrangian()?;
        check_forward_input(n, q, qd, tau, qdd)?;
        if let Net::Fallback(m) = &self.net {
            let d = m.as_delan().expect("fallback is a DeLaN");
            let dt = m.params().dtype();
            let out = d.forward(
                &Self::candle_row(q, dt)?,
                &Self::candle_row(qd, dt)?,
                &Self::candle_row(tau, dt)?,
            )?;
            return Self::candle_host(&out, qdd);
        }
        let props = match &self.net {
            Net::Delan(d) => d.props,
            _ => unreachable!("checked"),
        };
        if !props.affine_in_qdd {
            return Err(Error::Config(
                "the prior is not affine in qdd: forward dynamics would be an implicit equation"
                    .into(),
            ));
        }
        Self::load_state(&mut self.s, q, Some(qd), None);
        self.delan_forces(false)?;
        let f = &self.s.forces;
        for i in 0..n {
            let mut r = tau[i].to_f64() - f.coriolis[i] - f.gravity[i];
            for p in &f.parts {
                r -= p[i];
            }
            self.s.rhs[i] = r;
        }
        let Net::Delan(d) = &mut self.net else {
            unreachable!("checked")
        };
        let s = &mut self.s;
        let mut chol = std::mem::take(&mut s.chol);
        let mut h = std::mem::take(&mut s.h);
        // A prior that parametrises H^-1 (Hamiltonian): one product, no factorisation.
        if with_views(d, s, |prior, x, _| prior.inverse_mass_matrix(&x, &mut h)) {
            for i in 0..n {
                chol[i] = (0..n).map(|j| h[i * n + j] * s.rhs[j]).sum();
            }
            s.rhs.copy_from_slice(&chol[..n]);
            (s.chol, s.h) = (chol, h);
            for i in 0..n {
                qdd[i] = U::from_f64(self.s.rhs[i]);
            }
            return Ok(());
        }
        let have_factor = props.forward_regularisation == 0.0
            && with_views(d, s, |prior, x, _| prior.mass_factor(&x, &mut chol));
        let result = if have_factor {
            linalg::cholesky_solve(&chol, &mut s.rhs, n);
            Ok(())
        } else {
            with_views(d, s, |prior, x, _| prior.mass_matrix(&x, &mut h));
            for i in 0..n {
                h[i * n + i] += props.forward_regularisation;
            }
            let numerical = |reason| Error::Numerical {
                what: "forward dynamics".into(),
                reason,
            };
            if props.mass_matrix_pd {
                linalg::cholesky(&h, &mut chol, n)
                    .map(|()| linalg::cholesky_solve(&chol, &mut s.rhs, n))
                    .map_err(numerical)
            } else {
                // Not positive definite by construction (black-box Lagrangian): LU with
                // pivoting, as the candle model's forward dynamics.
                chol.copy_from_slice(&h);
                linalg::lu(&mut chol, &mut s.perm, n)
                    .map(|()| linalg::lu_solve(&chol, &s.perm, &mut s.rhs, n))
                    .map_err(numerical)
            }
        };
        (s.chol, s.h) = (chol, h);
        result?;
        for i in 0..n {
            qdd[i] = U::from_f64(self.s.rhs[i]);
        }
        Ok(())
    }

    /// Kinetic energy T = 1/2 qd^T H qd and, where the prior has one, the potential V(q).
    pub fn energy(&mut self, q: &[T], qd: &[T]) -> Result<(T, Option<T>)> {
        self.require_lagrangian()?;
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        if let Net::Fallback(m) = &self.net {
            let d = m.as_delan().expect("fallback is a DeLaN");
            let dt = m.params().dtype();
            let (qt, qdt) = (Self::candle_row(q, dt)?, Self::candle_row(qd, dt)?);
            let t: Vec<f64> = d
                .kinetic_energy(&qt, &qdt)?
                .to_dtype(DType::F64)?
                .to_vec1()?;
            let v = d
                .potential_energy(&qt)?
                .map(|v| -> Result<f64> { Ok(v.to_dtype(DType::F64)?.to_vec1::<f64>()?[0]) })
                .transpose()?;
            return Ok((T::from_f64(t[0]), v.map(T::from_f64)));
        }
        Self::load_state(&mut self.s, q, Some(qd), None);
        self.fill_mass_matrix()?;
        let s = &self.s;
        let mut t = 0.0;
        for i in 0..n {
            let mut hq = 0.0;
            for j in 0..n {
                hq += s.h[i * n + j] * s.qd[j];
            }
            t += s.qd[i] * hq;
        }
        let Net::Delan(d) = &mut self.net else {
            unreachable!("checked")
        };
        let v = with_views(d, &mut self.s, |prior, x, _| prior.potential_energy(&x));
        Ok((T::from_f64(0.5 * t), v.map(T::from_f64)))
    }
}
