//! Rollouts against delan-sim: a DeLaN whose prior is the two-link arm's closed-form
//! dynamics rolls out exactly as delan-sim's ABA through the same integrator, and the
//! integrators behave as their orders say.
use delan_control::rigid_step::RigidStep;
use delan_core::candle::{DType, Device, Tensor};
use delan_core::model::{Delan, InverseDynamics, Model};
use delan_core::nn::activation::Activation;
use delan_core::nn::layer::LayerInit;
use delan_core::prior::{Forces, HeadSpec, Prior, PriorInput};
use delan_core::rollout::{rollout, Integrator, ModelStep};
use delan_core::{Features, NetworkConfig};
use delan_sim::{model_from_str, robots::TWO_LINK_URDF, Data, UrdfOptions};

/// The two-link arm of `two_link_arm.urdf` in closed form (joints about x, links along y,
/// gravity -z, q = 0 horizontal), with a1..a3 from its masses, lengths and inertias:
///
/// ```text
/// H = [a1 + 2 a2 cos q2, a3 + a2 cos q2; a3 + a2 cos q2, a3]
/// c = a2 sin q2 [-(2 qd1 qd2 + qd2^2), qd1^2]
/// g = gr [(m1 lc1 + m2 l1) cos q1 + m2 lc2 cos(q1 + q2), m2 lc2 cos(q1 + q2)]
/// ```
///
/// Its one head is declared only because a DeLaN needs one; it is never read.
#[derive(Debug)]
struct TwoLinkTruth {
    a: [f64; 3],
    g: [f64; 2],
}

impl TwoLinkTruth {
    fn new() -> Self {
        let (m1, m2) = (0.07013999943888001, 0.04675999962591999);
        let (i1, i2) = (0.16761458333330015, 0.017614583333300016);
        let (l1, lc1, lc2) = (3.27, 1.635, 3.27);
        let gr = 9.81;
        Self {
            a: [
                i1 + m1 * lc1 * lc1 + i2 + m2 * (l1 * l1 + lc2 * lc2),
                m2 * l1 * lc2,
                i2 + m2 * lc2 * lc2,
            ],
            g: [gr * (m1 * lc1 + m2 * l1), gr * m2 * lc2],
        }
    }

    fn col(t: &Tensor, j: usize) -> Tensor {
        t.narrow(1, j, 1).unwrap()
    }
}

impl Prior for TwoLinkTruth {
    fn name(&self) -> &str {
        "two-link-truth"
    }
    fn config(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
    fn heads(&self, _n: usize) -> Vec<HeadSpec> {
        vec![HeadSpec {
            name: "unused",
            size: 1,
            activation: Activation::Linear,
            shift: 0.0,
            init: LayerInit {
                gain: 1.0,
                bias: None,
            },
            own_trunk: false,
        }]
    }
    fn forces(&self, x: &PriorInput<'_>) -> delan_core::Result<Forces> {
        let [a1, a2, a3] = self.a;
        let (q1, q2) = (Self::col(x.q, 0), Self::col(x.q, 1));
        let (qd1, qd2) = (Self::col(x.qd, 0), Self::col(x.qd, 1));
        let (qdd1, qdd2) = (Self::col(x.qdd, 0), Self::col(x.qdd, 1));
        let (c2, s2) = (q2.cos()?, q2.sin()?);
        let h11 = c2.affine(2.0 * a2, a1)?;
        let h12 = c2.affine(a2, a3)?;
        let inertial = Tensor::cat(
            &[
                ((&h11 * &qdd1)? + (&h12 * &qdd2)?)?,
                ((&h12 * &qdd1)? + qdd2.affine(a3, 0.0)?)?,
            ],
            1,
        )?;
        let cor1 = ((&qd1 * &qd2)?.affine(2.0, 0.0)? + qd2.sqr()?)?
            .mul(&s2)?
            .affine(-a2, 0.0)?;
        let cor2 = (qd1.sqr()? * &s2)?.affine(a2, 0.0)?;
        let c12 = (&q1 + &q2)?.cos()?;
        let g1 = (q1.cos()?.affine(self.g[0], 0.0)? + c12.affine(self.g[1], 0.0)?)?;
        let g2 = c12.affine(self.g[1], 0.0)?;
        Ok(Forces {
            inertial,
            coriolis: Tensor::cat(&[cor1, cor2], 1)?,
            gravity: Tensor::cat(&[g1, g2], 1)?,
            non_conservative: Vec::new(),
        })
    }
    fn mass_matrix(&self, x: &PriorInput<'_>) -> delan_core::Result<Tensor> {
        let [a1, a2, a3] = self.a;
        let c2 = Self::col(x.q, 1).cos()?;
        let h11 = c2.affine(2.0 * a2, a1)?;
        let h12 = c2.affine(a2, a3)?;
        let h22 = h12.affine(0.0, a3)?;
        let row0 = Tensor::cat(&[&h11, &h12], 1)?;
        let row1 = Tensor::cat(&[&h12, &h22], 1)?;
        Ok(Tensor::stack(&[row0, row1], 1)?)
    }
}

fn truth_model() -> Model {
    let net = NetworkConfig::new(2, 4, 1, Activation::Tanh).unwrap();
    Model::Delan(
        Delan::with_prior(
            net,
            Features::Raw,
            Box::new(TwoLinkTruth::new()),
            DType::F64,
            0,
        )
        .unwrap(),
    )
}

fn rigid() -> RigidStep {
    RigidStep::new(model_from_str(TWO_LINK_URDF, &UrdfOptions::new()).unwrap())
}

/// Torques that swing the arm through large motions: gravity at q = 0 plus slow sines.
fn torques(steps: usize, batch: usize, dt: f64) -> Vec<f64> {
    let mut tau = Vec::with_capacity(steps * batch * 2);
    for k in 0..steps {
        let t = k as f64 * dt;
        for b in 0..batch {
            let p = b as f64;
            tau.push(3.0 * (1.3 * t + p).sin() + 1.5);
            tau.push(0.8 * (2.1 * t - p).cos() + 0.3);
        }
    }
    tau
}

/// The closed-form prior is the URDF's arm: its inverse dynamics equal delan-sim's RNEA.
#[test]
fn the_closed_form_prior_is_the_urdf_arm() {
    let model = truth_model();
    let sim = model_from_str(TWO_LINK_URDF, &UrdfOptions::new()).unwrap();
    let mut data = Data::new(&sim);
    let states = [
        ([0.3, -1.1], [0.7, 2.0], [-1.5, 0.4]),
        ([2.8, 0.9], [-3.0, 0.1], [0.2, -2.2]),
    ];
    for (q, qd, qdd) in states {
        let t = |v: [f64; 2]| Tensor::from_slice(&v, (1, 2), &Device::Cpu).unwrap();
        let tau: Vec<f64> = model
            .inverse(&t(q), &t(qd), &t(qdd))
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let want = delan_sim::rnea(&sim, &mut data, &q, &qd, &qdd);
        for j in 0..2 {
            assert!(
                (tau[j] - want[j]).abs() < 1e-12,
                "joint {j}: {} vs {}",
                tau[j],
                want[j]
            );
        }
    }
}

/// 1,000 steps of each integrator, batch 3: the learned-model path (candle forward
/// dynamics with its differentiable solve) and ABA agree within 1e-10 in q and qd.
#[test]
fn an_exact_prior_rolls_out_as_aba_through_the_same_integrator() {
    let model = truth_model();
    let (steps, batch, dt) = (1000, 3, 0.002);
    let q0 = [0.1, 0.4, -0.5, 1.0, 1.2, -0.3];
    let qd0 = [0.0, 0.0, 1.0, -0.5, -2.0, 0.3];
    let tau = torques(steps, batch, dt);
    for integ in [
        Integrator::Euler,
        Integrator::SymplecticEuler,
        Integrator::Rk4,
    ] {
        let ours = rollout(
            &mut ModelStep::new(&model).unwrap(),
            integ,
            dt,
            &q0,
            &qd0,
            &tau,
        )
        .unwrap();
        let theirs = rollout(&mut rigid(), integ, dt, &q0, &qd0, &tau).unwrap();
        let dq = ours
            .q
            .iter()
            .zip(&theirs.q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let dv = ours
            .qd
            .iter()
            .zip(&theirs.qd)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let travel = theirs
            .q_at(steps)
            .iter()
            .zip(&q0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        eprintln!("{integ}: max |dq| {dq:.2e}, max |dqd| {dv:.2e} over {steps} steps (travel {travel:.2} rad)");
        assert!(travel > 0.5, "{integ}: the arm barely moved ({travel})");
        assert!(dq < 1e-10 && dv < 1e-10, "{integ}: dq {dq:e}, dqd {dv:e}");
    }
    // Model::rollout on tensors is the same numbers.
    let t = |v: &[f64], shape: &[usize]| Tensor::from_slice(v, shape, &Device::Cpu).unwrap();
    let (q, _) = model
        .rollout(
            &t(&q0, &[3, 2]),
            &t(&qd0, &[3, 2]),
            &t(&tau, &[steps, 3, 2]),
            dt,
            Integrator::Rk4,
        )
        .unwrap();
    let q: Vec<f64> = q.flatten_all().unwrap().to_vec1().unwrap();
    let host = rollout(&mut rigid(), Integrator::Rk4, dt, &q0, &qd0, &tau).unwrap();
    assert_eq!(q.len(), host.q.len());
    assert!(q.iter().zip(&host.q).all(|(a, b)| (a - b).abs() < 1e-10));
}

/// A passive rollout (tau = 0) for 20 s of the arm released at rest 0.5 rad off its
/// hanging equilibrium: explicit Euler's energy error grows (secular drift: the mean of
/// E - E0 over the last tenth of the run), symplectic Euler's stays an order smaller and
/// RK4 (fourth order) holds E to round-off; E is delan-sim's T + V of each state.
///
/// On the state (q, qd) the public code's symplectic Euler is exactly symplectic only for a
/// constant mass matrix; released from the horizontal (chaotic, H varying strongly) both
/// first-order schemes drift (measured: mean E - E0 over the last 2 s +0.31 J explicit,
/// -0.19 J symplectic), so this test states the regular regime.
#[test]
fn symplectic_euler_bounds_the_energy_drift_that_explicit_euler_accumulates() {
    let model = truth_model();
    let sim = model_from_str(TWO_LINK_URDF, &UrdfOptions::new()).unwrap();
    let mut data = Data::new(&sim);
    let (steps, dt) = (10_000, 0.002);
    let q0 = [-std::f64::consts::FRAC_PI_2 + 0.5, 0.3];
    let qd0 = [0.0, 0.0];
    let tau = vec![0.0; steps * 2];
    // (mean of E - E0 over the first tenth, over the last tenth, max |E - E0|).
    let mut drift = |integ: Integrator| -> (f64, f64, f64) {
        let r = rollout(
            &mut ModelStep::new(&model).unwrap(),
            integ,
            dt,
            &q0,
            &qd0,
            &tau,
        )
        .unwrap();
        let e0 = delan_sim::total_energy(&sim, &mut data, &q0, &qd0);
        let de: Vec<f64> = (0..=steps)
            .map(|k| delan_sim::total_energy(&sim, &mut data, r.q_at(k), r.qd_at(k)) - e0)
            .collect();
        let tenth = steps / 10;
        let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
        (
            mean(&de[1..=tenth]),
            mean(&de[steps - tenth..]),
            de.iter().map(|v| v.abs()).fold(0.0, f64::max),
        )
    };
    let euler = drift(Integrator::Euler);
    let symplectic = drift(Integrator::SymplecticEuler);
    let rk4 = drift(Integrator::Rk4);
    for (name, (first, last, max)) in [
        ("explicit Euler", euler),
        ("symplectic Euler", symplectic),
        ("RK4", rk4),
    ] {
        eprintln!(
            "passive 20 s at dt {dt}, {name}: mean E - E0 over the first 2 s {first:+.3e} J, over the last 2 s {last:+.3e} J, max |E - E0| {max:.3e} J"
        );
    }
    // Explicit Euler gains energy, and more as time goes on.
    assert!(
        euler.1 > 0.0 && euler.1 > 3.0 * euler.0.abs(),
        "explicit Euler {euler:?}"
    );
    // Symplectic Euler: no growth of the mean error.
    assert!(
        symplectic.1.abs() * 10.0 < euler.1,
        "symplectic {symplectic:?} vs explicit {euler:?}"
    );
    assert!(rk4.2 < 1e-6, "rk4 {rk4:?}");
}
