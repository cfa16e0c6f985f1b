//! A compiled model (the DeLaN's trunk, heads and prior networks, the FF-NN, the candle
//! fallback or a fitted kind), its preallocated workspace, and the passes that fill the
//! workspace from a state: features, trunk and heads, then the prior's networks.
// Index loops over several equally long arrays read more plainly than zipped iterators here.
#![allow(clippy::needless_range_loop)]

use super::layer::{FusedHeads, Layer};
use crate::cpu::real::Real;
use crate::cpu::simd::Kernel;
use crate::error::{Error, Result};
use crate::learners::kinds::Baseline;
use crate::model::Model;
use crate::nn::features::Features;
use crate::prior::{
    HeadView, ImplicitStep, NetView, NetworkInput, Properties, ScalarForces, ScalarInput,
    ScalarPrior,
};
use std::sync::Arc;

/// Most heads and networks a compiled prior can have (the views live on the stack).
pub(super) const MAX_HEADS: usize = 8;
pub(super) const MAX_NETWORKS: usize = 4;

/// One of the prior's networks, compiled.
#[derive(Clone, Debug)]
pub(super) struct NetC<T> {
    pub(super) input: NetworkInput,
    pub(super) features: Features,
    pub(super) layers: Vec<Layer<T>>,
    /// Carries the Jacobian over x = (q, qd) and the Hessian rows of the qd directions.
    pub(super) second_order: bool,
    /// The prior's forces with qdd read only the Hessian-vector products
    /// ([`crate::prior::NetworkSpec::forces_hvp`]): an inverse query carries those.
    pub(super) forces_hvp: bool,
    /// Rows of a full pass: 1 (plain) or 1 + 2n + 2n^2 (second order; a pass of
    /// Hessian-vector products has 3 + 4n, see [`hvp_rows`]).
    pub(super) rows: usize,
    /// Largest padded layer width.
    pub(super) width: usize,
}

/// A DeLaN compiled: trunk, heads, the prior's networks and its compiled terms.
#[derive(Clone, Debug)]
pub(super) struct DelanNet<T> {
    pub(super) features: Features,
    pub(super) trunk: Vec<Layer<T>>,
    /// The heads' own trunk, where configured.
    pub(super) trunk2: Option<Vec<Layer<T>>>,
    /// Per head: reads trunk2.
    pub(super) own_trunk: Vec<bool>,
    pub(super) heads: Vec<Layer<T>>,
    /// The heads on the shared trunk, fused into one product.
    pub(super) fused: Option<FusedHeads<T>>,
    pub(super) networks: Vec<NetC<T>>,
    pub(super) prior: Box<dyn ScalarPrior>,
    pub(super) props: Properties,
}

#[derive(Clone, Debug)]
pub(super) enum Net<T> {
    Delan(Box<DelanNet<T>>),
    /// The FF-NN: [q, qd, qdd] -> tau, or with `forward` [q, qd, tau] -> qdd (the
    /// forward-trained `ffnn-forward`).
    Ffnn {
        layers: Vec<Layer<T>>,
        forward: bool,
    },
    /// A prior without a compiled path: its candle code at batch 1 (allocating).
    Fallback(Arc<Model>),
    /// A fitted baseline kind; `x` holds [q, qd, qdd], `y` the torque in f64.
    Baseline {
        model: Box<dyn Baseline>,
        x: Vec<f64>,
        y: Vec<f64>,
    },
}

/// Preallocated workspace.
#[derive(Clone, Debug)]
pub(super) struct Scratch<T> {
    /// Ping-pong layer buffers, (n + 1) x max width.
    pub(super) a: Vec<T>,
    pub(super) b: Vec<T>,
    /// Pre-activations of the fused heads, (n + 1) x fused stride.
    pub(super) hf: Vec<T>,
    /// The second trunk's ping-pong buffers (empty without one).
    pub(super) a2: Vec<T>,
    pub(super) b2: Vec<T>,
    /// Head outputs: value row then n Jacobian rows each, row stride padded(size).
    pub(super) heads: Vec<Vec<T>>,
    /// The head outputs in f64 (only for T = f32).
    pub(super) heads64: Vec<Vec<f64>>,
    /// Network ping-pong buffers (rows x width) and outputs in f64.
    pub(super) na: Vec<T>,
    pub(super) nb: Vec<T>,
    /// First-layer pre-activations of the Jacobian rows of a second-order network.
    pub(super) nja: Vec<f64>,
    pub(super) nets64: Vec<Vec<f64>>,
    /// The state in f64.
    pub(super) q: Vec<f64>,
    pub(super) qd: Vec<f64>,
    pub(super) qdd: Vec<f64>,
    /// What the networks read in qd's slot (qd, or an implicit prior's iterate, the
    /// black-box Hamiltonian's momentum p), and the prior's next iterate.
    pub(super) nv: Vec<f64>,
    pub(super) nv_next: Vec<f64>,
    /// What the last pass of the networks carried (see [`Pass`]).
    pub(super) pass: Pass,
    pub(super) zero: Vec<f64>,
    /// The prior's outputs.
    pub(super) forces: ScalarForces,
    /// n x n matrices in f64 for the factorisation.
    pub(super) h: Vec<f64>,
    pub(super) chol: Vec<f64>,
    /// Row permutation of an LU factorisation (a mass matrix that need not be positive
    /// definite).
    pub(super) perm: Vec<usize>,
    pub(super) rhs: Vec<f64>,
    /// Feature evaluation in f64: q, features, their Jacobian.
    pub(super) fq: Vec<f64>,
    pub(super) fx: Vec<f64>,
    pub(super) fj: Vec<f64>,
    /// Activation workspace: pre-activations in, values out; first and second derivatives.
    pub(super) va: Vec<f64>,
    pub(super) vd: Vec<f64>,
    pub(super) vdd: Vec<f64>,
    /// Zeros, and the outputs of the three-evaluation decomposition.
    pub(super) zero_t: Vec<T>,
    pub(super) t1: Vec<T>,
    pub(super) t2: Vec<T>,
    pub(super) t3: Vec<T>,
}

/// What a pass of the prior's networks carries beside the value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Pass {
    /// Second-order networks: the Jacobian over x = (q, qd) and the Hessian rows.
    Full,
    /// An inverse query's: networks with `forces_hvp` carry the Jacobian and only the
    /// Hessian-vector products instead of whole Hessian rows.
    Hvp,
    /// A canonical query's ([`ScalarPrior::canonical`]): the Jacobian over (q, p) alone.
    Gradient,
}

/// Copies `src` (T) into `dst` (f64).
#[inline(always)]
pub(super) fn widen<T: Real>(src: &[T], dst: &mut [f64]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = s.to_f64();
    }
}

/// [`run_heads`] at the q already loaded in the scratch (`s.q`), which it lends out for the
/// call rather than copying: every query's first step.
#[inline]
pub(super) fn run_heads_at_state<T: Real>(d: &DelanNet<T>, s: &mut Scratch<T>, kernel: Kernel) {
    let q = std::mem::take(&mut s.q);
    run_heads(d, s, kernel, &q);
    s.q = q;
}

/// Runs features, trunk and heads for q; leaves head outputs in the scratch.
#[inline]
fn run_heads<T: Real>(d: &DelanNet<T>, s: &mut Scratch<T>, kernel: Kernel, q: &[f64]) {
    if d.heads.is_empty() {
        return;
    }
    let n = q.len();
    let rows = n + 1;
    // Row 0: features; rows 1..: their Jacobian rows, one per q direction.
    let fw = d.features.width(n);
    s.fq.copy_from_slice(q);
    d.features
        .eval_scalar(&s.fq, &mut s.fx[..fw], &mut s.fj[..n * fw]);
    for j in 0..fw {
        s.a[j] = T::from_f64(s.fx[j]);
    }
    for k in 0..n * fw {
        s.a[fw + k] = T::from_f64(s.fj[k]);
    }
    if d.trunk2.is_some() {
        s.a2[..rows * fw].copy_from_slice(&s.a[..rows * fw]);
    }
    let (va, vd) = (&mut s.va, &mut s.vd);
    // Runs a trunk over ping-pong buffers; returns which buffer holds the output.
    let run =
        |layers: &[Layer<T>], a: &mut Vec<T>, b: &mut Vec<T>, va: &mut [f64], vd: &mut [f64]| {
            let (mut in_a, mut x_stride) = (true, fw);
            for layer in layers {
                if in_a {
                    layer.apply(a, x_stride, rows, b, kernel, va, vd);
                } else {
                    layer.apply(b, x_stride, rows, a, kernel, va, vd);
                }
                in_a = !in_a;
                x_stride = layer.stride;
            }
            (in_a, x_stride)
        };
    let (in_a, stride) = run(&d.trunk, &mut s.a, &mut s.b, va, vd);
    let shared: &[T] = if in_a { &s.a } else { &s.b };
    let own: (&[T], usize) = match &d.trunk2 {
        Some(t2) => {
            let (in_a2, st2) = run(t2, &mut s.a2, &mut s.b2, va, vd);
            (if in_a2 { &s.a2 } else { &s.b2 }, st2)
        }
        None => (shared, stride),
    };
    if let Some(f) = &d.fused {
        kernel.affine_rows(shared, stride, rows, f.inputs, &f.wt, f.stride, &mut s.hf);
    }
    for (h, out) in s.heads.iter_mut().enumerate() {
        match d
            .fused
            .as_ref()
            .and_then(|f| f.parts.iter().find(|p| p.0 == h).map(|p| (f, p.1)))
        {
            Some((f, col)) => {
                d.heads[h].finish(Some((&s.hf, f.stride, col)), rows, out, kernel, va, vd)
            }
            None => {
                let (x, st) = if d.own_trunk[h] {
                    own
                } else {
                    (shared, stride)
                };
                d.heads[h].apply(x, st, rows, out, kernel, va, vd);
            }
        }
    }
    for (src, dst) in s.heads.iter().zip(s.heads64.iter_mut()) {
        widen(src, dst);
    }
}

/// Rows of a second-order network's pass of Hessian-vector products: the value, 2n + 2
/// Jacobian rows (the basis, then (0, qdd) and (qd, 0)), and n x 2 Hessian rows.
pub(super) fn hvp_rows(n: usize) -> usize {
    3 + 4 * n
}

/// Runs the prior's networks at (q, nv, qdd); leaves their outputs in `nets64`. With
/// [`Pass::Hvp`] (an inverse query), networks with `forces_hvp` carry only the
/// Hessian-vector products along (0, qdd) and (qd, 0); with [`Pass::Gradient`],
/// second-order networks carry only their Jacobian over (q, nv).
pub(super) fn run_networks<T: Real>(
    d: &DelanNet<T>,
    s: &mut Scratch<T>,
    kernel: Kernel,
    qdd_zero: bool,
    pass: Pass,
) {
    s.pass = pass;
    let hvp = pass == Pass::Hvp;
    let n = s.q.len();
    for (c, out64) in d.networks.iter().zip(s.nets64.iter_mut()) {
        let fw = c.features.width(n);
        c.features
            .eval_scalar(&s.q, &mut s.fx[..fw], &mut s.fj[..n * fw]);
        let qdd: &[f64] = if qdd_zero { &s.zero } else { &s.qdd };
        let na = &mut s.na;
        // Row 0: [features(q), qd(, qdd)].
        let w = c.width;
        for j in 0..fw {
            na[j] = T::from_f64(s.fx[j]);
        }
        for k in 0..n {
            na[fw + k] = T::from_f64(s.nv[k]);
        }
        let mut inputs = fw + n;
        if c.input == NetworkInput::QQdQdd {
            for k in 0..n {
                na[fw + n + k] = T::from_f64(qdd[k]);
            }
            inputs += n;
        }
        let out_stride = c.layers.last().map_or(0, |l| l.stride);
        if !c.second_order {
            let (mut src, mut dst) = (&mut s.na, &mut s.nb);
            let mut x_stride = inputs;
            for layer in &c.layers {
                layer.apply(src, x_stride, 1, dst, kernel, &mut s.va, &mut s.vd);
                x_stride = layer.stride;
                std::mem::swap(&mut src, &mut dst);
            }
            widen(&src[..out_stride], &mut out64[..out_stride]);
            continue;
        }
        // Jacobian rows 1..=2n over x = (q, qd): [df/dq_k, 0] and [0, e_k]; the
        // Hessian rows (qd_r, x_k) start at zero (qd enters linearly).
        let m = 2 * n;
        for k in 0..m {
            let row = &mut na[(1 + k) * w..(1 + k) * w + inputs];
            for (j, v) in row.iter_mut().enumerate() {
                *v = if k < n {
                    if j < fw {
                        T::from_f64(s.fj[k * fw + j])
                    } else {
                        T::ZERO
                    }
                } else if j == fw + (k - n) {
                    T::from_f64(1.0)
                } else {
                    T::ZERO
                };
            }
        }
        if pass == Pass::Gradient {
            // Value and Jacobian rows only: each layer as a first-order one (the rows
            // through a layer are g(a) and g'(a) * da_k, as for the heads).
            let (mut src, mut dst) = (&mut s.na, &mut s.nb);
            let mut x_stride = w;
            for layer in &c.layers {
                layer.apply(src, x_stride, 1 + m, dst, kernel, &mut s.va, &mut s.vd);
                x_stride = layer.stride;
                std::mem::swap(&mut src, &mut dst);
            }
            widen(
                &src[..(1 + m) * out_stride],
                &mut out64[..(1 + m) * out_stride],
            );
            continue;
        }
        let products = hvp && c.forces_hvp;
        // A pass of Hessian-vector products appends the directions (0, qdd) and (qd, 0)
        // (rows 2n + 1 and 2n + 2) and takes them as the only second directions.
        let (jac_rows, second, rows_out) = if products {
            for (d, row) in [m + 1, m + 2].into_iter().enumerate() {
                let row = &mut na[row * w..row * w + inputs];
                for (j, v) in row.iter_mut().enumerate() {
                    *v = if d == 0 {
                        if j >= fw && j < fw + n {
                            T::from_f64(qdd[j - fw])
                        } else {
                            T::ZERO
                        }
                    } else if j < fw {
                        T::from_f64((0..n).map(|k| s.qd[k] * s.fj[k * fw + j]).sum())
                    } else {
                        T::ZERO
                    };
                }
            }
            (m + 2, (m, 2), hvp_rows(n))
        } else {
            (m, (0, m), c.rows)
        };
        let (mut src, mut dst) = (&mut s.na, &mut s.nb);
        let mut x_stride = w;
        let mut first = true;
        for layer in &c.layers {
            // The first layer's input Hessian is zero: only the value and Jacobian rows
            // need the product.
            let rows = if first { 1 + jac_rows } else { rows_out };
            layer.apply2(
                src,
                x_stride,
                rows,
                first,
                n,
                (jac_rows, second),
                dst,
                kernel,
                (&mut s.va, &mut s.vd, &mut s.vdd),
                &mut s.nja,
            );
            x_stride = layer.stride;
            first = false;
            std::mem::swap(&mut src, &mut dst);
        }
        // Output rows: value, the Jacobian rows, the Hessian rows, each out_stride wide.
        widen(
            &src[..rows_out * out_stride],
            &mut out64[..rows_out * out_stride],
        );
    }
}

/// Most network passes of one implicit solve: a guard against a compiled prior that never
/// ends its iteration (the black-box Hamiltonian's own budget is at most 101 steps).
const MAX_IMPLICIT_PASSES: usize = 1000;

/// Runs the prior's networks at the loaded state (q, qd, qdd, or qdd = 0 with `qdd_zero`;
/// `hvp` for an inverse query, see [`run_networks`]).
/// For a prior whose networks read a solved input in qd's slot
/// ([`ScalarPrior::implicit_step`]), repeats the pass at each iterate it asks for; the
/// networks' outputs are then those at the solution. An error where the solve failed.
pub(super) fn run_networks_solved<T: Real>(
    d: &mut DelanNet<T>,
    s: &mut Scratch<T>,
    kernel: Kernel,
    qdd_zero: bool,
    hvp: bool,
) -> Result<()> {
    s.nv.copy_from_slice(&s.qd);
    let pass = if hvp { Pass::Hvp } else { Pass::Full };
    run_networks(d, s, kernel, qdd_zero, pass);
    for iteration in 0..MAX_IMPLICIT_PASSES {
        let mut next = std::mem::take(&mut s.nv_next);
        let step = with_views(d, s, |prior, x, _| {
            prior.implicit_step(&x, iteration, &mut next)
        });
        s.nv_next = next;
        match step {
            ImplicitStep::Done => return Ok(()),
            ImplicitStep::Again => {
                std::mem::swap(&mut s.nv, &mut s.nv_next);
                run_networks(d, s, kernel, qdd_zero, pass);
            }
            ImplicitStep::Failed { what, reason } => {
                return Err(Error::Numerical {
                    what: what.into(),
                    reason,
                })
            }
        }
    }
    Err(Error::Numerical {
        what: "the predictor's implicit solve".into(),
        reason: format!("the compiled prior asked for more than {MAX_IMPLICIT_PASSES} passes"),
    })
}

/// Calls `f` with the compiled prior, the views of the head and network outputs at the
/// loaded state, and the forces buffer (views live on the stack: no allocation).
#[inline(always)]
pub(super) fn with_views<T: Real, R>(
    d: &mut DelanNet<T>,
    s: &mut Scratch<T>,
    f: impl FnOnce(&mut dyn ScalarPrior, ScalarInput<'_>, &mut ScalarForces) -> R,
) -> R {
    let n = s.q.len();
    let empty = HeadView {
        data: &[],
        stride: 0,
        size: 0,
    };
    let mut heads = [empty; MAX_HEADS];
    let k = d.heads.len();
    for h in 0..k {
        let data: &[f64] = match T::as_f64(&s.heads[h]) {
            Some(v) => v,
            None => &s.heads64[h],
        };
        heads[h] = HeadView {
            data,
            stride: d.heads[h].stride,
            size: d.heads[h].outputs,
        };
    }
    let no_net = NetView {
        value: &[],
        jac: &[],
        hess: &[],
        hvp: &[],
        stride: 0,
    };
    let mut nets = [no_net; MAX_NETWORKS];
    for (j, c) in d.networks.iter().enumerate() {
        let st = c.layers.last().map_or(0, |l| l.stride);
        let buf = &s.nets64[j];
        let m = 2 * n;
        nets[j] = match (c.second_order, s.pass) {
            (true, Pass::Gradient) => NetView {
                value: &buf[..st],
                jac: &buf[st..(1 + m) * st],
                hess: &[],
                hvp: &[],
                stride: st,
            },
            (true, Pass::Hvp) if c.forces_hvp => NetView {
                value: &buf[..st],
                jac: &buf[st..(1 + m) * st],
                hess: &[],
                hvp: &buf[(3 + m) * st..hvp_rows(n) * st],
                stride: st,
            },
            (true, _) => NetView {
                value: &buf[..st],
                jac: &buf[st..(1 + m) * st],
                hess: &buf[(1 + m) * st..c.rows * st],
                hvp: &[],
                stride: st,
            },
            (false, _) => NetView {
                value: &buf[..st],
                jac: &[],
                hess: &[],
                hvp: &[],
                stride: st,
            },
        };
    }
    let x = ScalarInput {
        q: &s.q,
        qd: &s.qd,
        net_qd: &s.nv,
        qdd: Some(&s.qdd),
        heads: &heads[..k],
        networks: &nets[..d.networks.len()],
    };
    f(d.prior.as_mut(), x, &mut s.forces)
}
