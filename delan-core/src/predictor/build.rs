//! Compiling a model into a [`Predictor`]: the flat weights and the workspace sized once,
//! and what the compiled model can answer.
use super::layer::{layers, FusedHeads, Layer};
use super::net::{hvp_rows, DelanNet, Net, NetC, Scratch, MAX_HEADS, MAX_NETWORKS};
use crate::cpu::real::Real;
use crate::cpu::simd::{padded, Kernel, KernelLevel};
use crate::error::{Error, Result};
use crate::io::checkpoint;
use crate::model::{InverseDynamics, Model};
use crate::prior::{Registry, ScalarForces};
use std::path::Path;
use std::sync::Arc;

/// Torque components of one sample, written by [`Predictor::decompose`]; make one of the
/// right sizes with [`Predictor::components`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Components<T> {
    pub inertial: Vec<T>,
    pub coriolis: Vec<T>,
    pub gravity: Vec<T>,
    /// tau_nc, the sum of the non-conservative parts (empty for a conservative model).
    pub non_conservative_total: Vec<T>,
    /// The parts of tau_nc in [`Predictor::non_conservative_parts`] order.
    pub parts: Vec<Vec<T>>,
}

/// A trained model as flat weights plus a workspace: `Send`, cheap to clone (weights are
/// shared, the workspace is copied), allocation-free after construction when
/// [`Predictor::is_realtime`].
#[derive(Clone, Debug)]
pub struct Predictor<T: Real = f64> {
    pub(super) n: usize,
    pub(super) net: Net<T>,
    pub(super) kernel: Kernel,
    /// Names of the non-conservative parts.
    pub(super) parts: Vec<&'static str>,
    pub(super) s: Scratch<T>,
}

impl<T: Real> Predictor<T> {
    /// Compiles a candle model: DeLaN with any prior (its compiled path, or the fallback
    /// through candle for a prior without one) or the FF-NN.
    pub fn new(model: &Model) -> Result<Self> {
        let n = model.n_dof();
        let (net, max_width, parts) = match model {
            Model::Delan(d) => {
                let prior = d.prior();
                let parts = prior.non_conservative();
                match prior.compile(n)? {
                    None => {
                        let copy = Arc::new(model.deep_copy()?);
                        (Net::Fallback(copy), 0, parts)
                    }
                    Some(mut compiled) => {
                        compiled.set_epsilon(T::EPSILON);
                        let trunk: Vec<Layer<T>> = layers(d.trunk())?;
                        let trunk2 = d.own_trunk().map(layers).transpose()?;
                        let heads: Vec<Layer<T>> = layers(d.head_layers())?;
                        let own_trunk = d.head_reads_own_trunk().to_vec();
                        let networks = d
                            .networks()
                            .iter()
                            .map(|(spec, mlp)| {
                                let ls: Vec<Layer<T>> = layers(mlp.layers())?;
                                let rows = if spec.second_order {
                                    1 + 2 * n + 2 * n * n
                                } else {
                                    1
                                };
                                let features = spec.features.unwrap_or_default();
                                let inputs = crate::model::network_input_width(spec, n);
                                let width = ls
                                    .iter()
                                    .map(|l| l.stride)
                                    .chain([padded(inputs)])
                                    .max()
                                    .unwrap_or(0);
                                Ok(NetC {
                                    input: spec.input,
                                    features,
                                    layers: ls,
                                    second_order: spec.second_order,
                                    forces_hvp: spec.second_order && spec.forces_hvp,
                                    rows,
                                    width,
                                })
                            })
                            .collect::<Result<Vec<_>>>()?;
                        if heads.len() > MAX_HEADS || networks.len() > MAX_NETWORKS {
                            return Err(Error::Config(format!(
                                "prior '{}': the predictor compiles at most {MAX_HEADS} heads and {MAX_NETWORKS} networks",
                                prior.name()
                            )));
                        }
                        let shared: Vec<usize> =
                            (0..heads.len()).filter(|&h| !own_trunk[h]).collect();
                        let width = trunk
                            .iter()
                            .map(|l| l.outputs)
                            .chain([d.features().width(n)])
                            .max()
                            .unwrap_or(0);
                        (
                            Net::Delan(Box::new(DelanNet {
                                features: d.features(),
                                fused: FusedHeads::new(&heads, &shared),
                                trunk,
                                trunk2,
                                own_trunk,
                                heads,
                                networks,
                                prior: compiled,
                                props: prior.properties(),
                            })),
                            width,
                            parts,
                        )
                    }
                }
            }
            Model::Ffnn(f) => {
                let layers: Vec<Layer<T>> = layers(f.layers())?;
                let width = layers
                    .iter()
                    .map(|l| l.outputs)
                    .chain([3 * n])
                    .max()
                    .unwrap_or(0);
                let forward = f.is_forward_model();
                (Net::Ffnn { layers, forward }, width, Vec::new())
            }
            Model::Baseline(b) => (
                Net::Baseline {
                    model: b.fitted(),
                    x: vec![0.0; 3 * n],
                    y: vec![0.0; n],
                },
                n,
                Vec::new(),
            ),
        };
        let rows = n + 1;
        let mut s = Scratch {
            a: vec![T::ZERO; rows * padded(max_width)],
            b: vec![T::ZERO; rows * padded(max_width)],
            hf: Vec::new(),
            a2: Vec::new(),
            b2: Vec::new(),
            heads: Vec::new(),
            heads64: Vec::new(),
            na: Vec::new(),
            nb: Vec::new(),
            nja: Vec::new(),
            nets64: Vec::new(),
            q: vec![0.0; n],
            qd: vec![0.0; n],
            qdd: vec![0.0; n],
            nv: vec![0.0; n],
            nv_next: vec![0.0; n],
            pass: super::net::Pass::Full,
            zero: vec![0.0; n],
            forces: ScalarForces::new(n, parts.len()),
            h: vec![0.0; n * n],
            chol: vec![0.0; n * n],
            perm: vec![0; n],
            rhs: vec![0.0; n],
            fq: vec![0.0; n],
            fx: vec![0.0; 2 * n],
            fj: vec![0.0; 2 * n * n],
            va: Vec::new(),
            vd: Vec::new(),
            vdd: Vec::new(),
            zero_t: vec![T::ZERO; n],
            t1: vec![T::ZERO; n],
            t2: vec![T::ZERO; n],
            t3: vec![T::ZERO; n],
        };
        let mut act_width = max_width.max(n);
        if let Net::Delan(d) = &net {
            if let Some(f) = &d.fused {
                s.hf = vec![T::ZERO; rows * f.stride];
            }
            if d.trunk2.is_some() {
                s.a2 = vec![T::ZERO; rows * padded(max_width)];
                s.b2 = vec![T::ZERO; rows * padded(max_width)];
            }
            let is_f64 = T::as_f64(&s.a).is_some();
            for h in &d.heads {
                s.heads.push(vec![T::ZERO; rows * h.stride]);
                if !is_f64 {
                    s.heads64.push(vec![0.0; rows * h.stride]);
                }
                act_width = act_width.max(h.outputs);
            }
            // A pass of Hessian-vector products can have more rows than a full one (n = 1).
            let rows = |c: &NetC<T>| {
                if c.forces_hvp {
                    c.rows.max(hvp_rows(n))
                } else {
                    c.rows
                }
            };
            let net_buf = d
                .networks
                .iter()
                .map(|c| rows(c) * c.width)
                .max()
                .unwrap_or(0);
            s.na = vec![T::ZERO; net_buf];
            s.nb = vec![T::ZERO; net_buf];
            for c in &d.networks {
                let out = c.layers.last().map_or(0, |l| l.stride);
                s.nets64.push(vec![0.0; rows(c) * out]);
                for l in &c.layers {
                    act_width = act_width.max(l.outputs);
                }
                if c.second_order {
                    // The pre-activation Jacobian rows: 2n, and 2 more in a pass of products.
                    s.nja.resize(s.nja.len().max((2 * n + 2) * c.width), 0.0);
                }
            }
        }
        s.va = vec![0.0; act_width];
        s.vd = vec![0.0; act_width];
        s.vdd = vec![0.0; act_width];
        let mut p = Self {
            n,
            net,
            kernel: Kernel::detect(),
            parts,
            s,
        };
        // One evaluation at construction, so no buffer is first touched inside a control
        // loop (and a compiled path that fails at once fails here).
        if p.is_realtime() {
            let z = vec![T::ZERO; n];
            let mut tau = vec![T::ZERO; n];
            if let Net::Ffnn { forward: true, .. } = &p.net {
                p.forward(&z, &z, &z, &mut tau)?;
            } else {
                p.inverse(&z, &z, &z, &mut tau)?;
            }
        }
        Ok(p)
    }

    /// Loads a checkpoint directory, its prior resolved through `registry` (no default: see
    /// [`checkpoint::load`]), and compiles it.
    pub fn from_checkpoint(dir: impl AsRef<Path>, registry: &Registry) -> Result<Self> {
        Self::new(&checkpoint::load(dir, registry)?.model)
    }

    /// The instruction-set level its kernels run at: [`KernelLevel::best`] unless set.
    pub fn kernel_level(&self) -> KernelLevel {
        self.kernel.level()
    }

    /// Runs its kernels at `level` from now on (a benchmark of each level, a test of the
    /// levels against each other); a level this CPU or build lacks is an error naming it
    /// and the [`KernelLevel::available`] ones. The answers change only by round-off.
    pub fn set_kernel_level(&mut self, level: KernelLevel) -> Result<()> {
        self.kernel = Kernel::at(level).ok_or_else(|| {
            let have: Vec<&str> = KernelLevel::available().iter().map(|l| l.name()).collect();
            Error::Config(format!(
                "kernel level {level} is not available on this CPU and build (available: {})",
                have.join(", ")
            ))
        })?;
        Ok(())
    }

    /// Floating-point operations of the matrix products in one [`Predictor::inverse`]:
    /// 2 r i o summed over every product of r rows through an i x o layer (padding not
    /// counted). With the core's peak rate it bounds the call's time from below; the
    /// activations, the prior's forces and the solves come on top. `None` for a baseline
    /// kind or a prior answered through candle.
    pub fn matrix_flops_per_inverse(&self) -> Option<u64> {
        let product = |rows: usize, l: &Layer<T>| 2 * (rows * l.inputs * l.outputs) as u64;
        match &self.net {
            Net::Ffnn {
                forward: false,
                layers,
            } => Some(layers.iter().map(|l| product(1, l)).sum()),
            // A forward FF-NN answers no inverse: its flops are those of a forward call.
            Net::Ffnn { forward: true, .. } => None,
            Net::Delan(d) => {
                let n = self.n;
                let rows = n + 1;
                let trunks = d.trunk.iter().chain(d.trunk2.iter().flatten());
                let mut flops: u64 = trunks.map(|l| product(rows, l)).sum();
                // A fused head is a block of the fused product: the same flops.
                flops += d.heads.iter().map(|l| product(rows, l)).sum::<u64>();
                for c in &d.networks {
                    for (k, l) in c.layers.iter().enumerate() {
                        // An inverse query of a network with forces_hvp carries the
                        // Hessian-vector products alone (see run_networks).
                        let r = match (c.second_order, c.forces_hvp, k) {
                            (false, _, _) => 1,
                            // The first layer's input Hessian is zero.
                            (true, false, 0) => 1 + 2 * n,
                            (true, true, 0) => 3 + 2 * n,
                            (true, false, _) => c.rows,
                            (true, true, _) => hvp_rows(n),
                        };
                        flops += product(r, l);
                    }
                }
                Some(flops)
            }
            Net::Fallback(_) | Net::Baseline { .. } => None,
        }
    }

    /// Degrees of freedom.
    pub fn n_dof(&self) -> usize {
        self.n
    }

    /// True for DeLaN (forward dynamics, mass matrix and energy available).
    pub fn is_lagrangian(&self) -> bool {
        matches!(self.net, Net::Delan(_) | Net::Fallback(_))
    }

    /// False when the prior has no compiled path and answers through candle (exact but
    /// allocating): such a predictor must not run inside a real-time loop.
    pub fn is_realtime(&self) -> bool {
        match &self.net {
            Net::Fallback(_) => false,
            Net::Baseline { model, .. } => model.realtime(),
            _ => true,
        }
    }

    /// The model kind's name for a baseline, `None` for DeLaN and the FF-NN.
    pub fn baseline_kind(&self) -> Option<&str> {
        match &self.net {
            Net::Baseline { model, .. } => Some(model.kind()),
            _ => None,
        }
    }

    /// Names of the non-conservative parts of [`Components::parts`] (empty for a
    /// conservative model).
    pub fn non_conservative_parts(&self) -> &[&'static str] {
        &self.parts
    }

    /// Components buffers of the right sizes for [`Predictor::decompose`].
    pub fn components(&self) -> Components<T> {
        let n = self.n;
        let k = self.parts.len();
        Components {
            inertial: vec![T::ZERO; n],
            coriolis: vec![T::ZERO; n],
            gravity: vec![T::ZERO; n],
            non_conservative_total: vec![T::ZERO; if k > 0 { n } else { 0 }],
            parts: vec![vec![T::ZERO; n]; k],
        }
    }
}
