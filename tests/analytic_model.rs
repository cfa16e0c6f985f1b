//! Across the crates: the simulator's exact dynamics of the two-link arm (CRBA, Coriolis and
//! gravity of delan-sim), wrapped as a delan-core model, score zero error on the character
//! dataset under delan-core's metrics (torque, each part of the decomposition, power), and a
//! zero-torque model does not. This pins the metric definitions to physics rather than to
//! themselves. (The real-time predictor's agreement with candle is checked in
//! delan-core/tests/predictor.rs; it compiles DeLaN models, not this wrapper.)
use candle_core::{DType, Device, Tensor};
use delan::control::Catalog;
use delan::core::dataset::{Samples, TrajectoryDataset, DEFAULT_TEST_LABELS};
use delan::core::nn::params::Params;
use delan::core::train::metrics::evaluate;
use delan::core::{Decomposition, InverseDynamics};
use delan::sim::{coriolis, crba, gravity, Data, Model};
use std::cell::RefCell;

struct Rigid {
    model: Model,
    data: RefCell<Data>,
    params: Params,
}

impl Rigid {
    fn terms(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> [Vec<f64>; 3] {
        let host = |t: &Tensor| -> Vec<f64> { t.flatten_all().unwrap().to_vec1().unwrap() };
        let (q, qd, qdd) = (host(q), host(qd), host(qdd));
        let n = self.model.nv();
        let mut data = self.data.borrow_mut();
        let (mut m, mut c, mut g) = (vec![], vec![], vec![]);
        for s in 0..q.len() / n {
            let r = s * n..(s + 1) * n;
            let h = crba(&self.model, &mut data, &q[r.clone()]).clone();
            for i in 0..n {
                m.push((0..n).map(|j| h[(i, j)] * qdd[s * n + j]).sum());
            }
            c.extend(coriolis(&self.model, &mut data, &q[r.clone()], &qd[r.clone()]).iter());
            g.extend(gravity(&self.model, &mut data, &q[r]).iter());
        }
        [m, c, g]
    }
}

fn tensor(v: Vec<f64>, n: usize) -> Tensor {
    let rows = v.len() / n;
    Tensor::from_vec(v, (rows, n), &Device::Cpu).unwrap()
}

impl InverseDynamics for Rigid {
    fn n_dof(&self) -> usize {
        self.model.nv()
    }
    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> delan::core::Result<Tensor> {
        Ok(self.decompose(q, qd, qdd)?.torque)
    }
    fn decompose(
        &self,
        q: &Tensor,
        qd: &Tensor,
        qdd: &Tensor,
    ) -> delan::core::Result<Decomposition> {
        let n = self.n_dof();
        let [m, c, g] = self.terms(q, qd, qdd);
        let tau: Vec<f64> = (0..m.len()).map(|i| m[i] + c[i] + g[i]).collect();
        Ok(Decomposition {
            torque: tensor(tau, n),
            inertial: tensor(m, n),
            coriolis: tensor(c, n),
            gravity: tensor(g, n),
            non_conservative: Vec::new(),
        })
    }
    fn params(&self) -> &Params {
        &self.params
    }
}

#[test]
fn exact_dynamics_score_zero_on_the_character_dataset() {
    let model = Catalog::builtin()
        .robot("two-link")
        .unwrap()
        .model()
        .unwrap();
    let data = RefCell::new(Data::new(&model));
    let rigid = Rigid {
        model,
        data,
        params: Params::new(DType::F64).unwrap(),
    };
    let ds = TrajectoryDataset::load_npz(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data/character_data.npz"
    ))
    .unwrap();
    let (_, test) = ds.split_by_labels(&DEFAULT_TEST_LABELS).unwrap();
    let samples = Samples::from_trajectories(&test).unwrap();
    let m = evaluate(&rigid, &samples).unwrap();
    assert_eq!(m.samples, 454);
    for (name, v) in [
        ("torque", m.torque_mse),
        ("inertial", m.inertial_mse.unwrap()),
        ("coriolis", m.coriolis_mse.unwrap()),
        ("gravity", m.gravity_mse.unwrap()),
        ("power", m.power_mse),
    ] {
        assert!(v < 1e-25, "{name} MSE of the exact model: {v}");
    }
    // And the trivial model (zero torque) is far off: the metric can fail.
    let zero = evaluate(&ZeroModel(Params::new(DType::F64).unwrap()), &samples).unwrap();
    assert!(zero.torque_mse > 0.1, "{}", zero.torque_mse);
}

struct ZeroModel(Params);

impl InverseDynamics for ZeroModel {
    fn n_dof(&self) -> usize {
        2
    }
    fn inverse(&self, q: &Tensor, _: &Tensor, _: &Tensor) -> delan::core::Result<Tensor> {
        Ok(q.zeros_like()?)
    }
    fn params(&self) -> &Params {
        &self.0
    }
}
