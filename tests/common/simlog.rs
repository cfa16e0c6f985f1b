//! Robot logs made by delan-sim: a bundled robot tracks a seeded sum of sines under
//! computed-torque control (RNEA plus PD) at 4 kHz, integrated by RK4, logged at the log's
//! rate with Gaussian sensor noise on q and qd, as a real arm's controller runs faster than
//! its logger. The true accelerations are kept for comparison.
use delan_control::Catalog;
use delan_sim::{rnea, Data, SensorNoise, Simulator, SimulatorConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What to simulate.
#[derive(Clone, Debug)]
pub struct LogSpec {
    pub robot: &'static str,
    pub rate_hz: f64,
    pub seconds: f64,
    /// Seeds the reference motion and the noise.
    pub seed: u64,
    pub q_std: f64,
    pub qd_std: f64,
}

/// A simulated log: (len, n) row-major arrays.
#[derive(Clone, Debug)]
pub struct SimLog {
    pub n_dof: usize,
    pub t: Vec<f64>,
    /// Measured (noisy) positions and velocities.
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    /// Applied torque (exact: it is the command).
    pub tau: Vec<f64>,
    /// The plant's acceleration at each sample.
    pub qdd_true: Vec<f64>,
}

/// Simulates `spec`: per joint three sines of 0.2-1.2 Hz, amplitudes summing to 0.6 rad.
pub fn simulate(spec: &LogSpec) -> SimLog {
    let model = Catalog::builtin()
        .robot(spec.robot)
        .unwrap()
        .model()
        .unwrap();
    let n = model.nv();
    let mut data = Data::new(&model);
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let waves: Vec<[(f64, f64, f64); 3]> = (0..n)
        .map(|_| {
            [0.3, 0.2, 0.1].map(|a| {
                let f = rng.gen_range(0.2..1.2);
                (
                    a,
                    std::f64::consts::TAU * f,
                    rng.gen_range(0.0..std::f64::consts::TAU),
                )
            })
        })
        .collect();
    let reference = |t: f64| {
        let mut r = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for (j, w) in waves.iter().enumerate() {
            for &(a, om, ph) in w {
                r.0[j] += a * (om * t + ph).sin();
                r.1[j] += a * om * (om * t + ph).cos();
                r.2[j] -= a * om * om * (om * t + ph).sin();
            }
        }
        r
    };
    // The control loop's torque is held over each of its steps, so the true acceleration
    // jumps at every control step; at 4 kHz those jumps are small beside any log rate.
    let substeps = (4000.0 / spec.rate_hz).ceil().max(1.0) as usize;
    let dt = 1.0 / (spec.rate_hz * substeps as f64);
    let noise = SensorNoise {
        q_std: spec.q_std,
        qd_std: spec.qd_std,
        qdd_std: 0.0,
        seed: spec.seed ^ 0x5eed,
    };
    let cfg = SimulatorConfig::new(dt).noise(noise);
    let mut sim = Simulator::new(
        Catalog::builtin()
            .robot(spec.robot)
            .unwrap()
            .model()
            .unwrap(),
        cfg,
    )
    .unwrap();
    let (q0, qd0, _) = reference(0.0);
    sim.set_state(&q0, &qd0).unwrap();
    let steps = (spec.seconds * spec.rate_hz).round() as usize * substeps;
    let mut log = SimLog {
        n_dof: n,
        t: Vec::with_capacity(steps / substeps),
        q: Vec::with_capacity(steps / substeps * n),
        qd: Vec::with_capacity(steps / substeps * n),
        tau: Vec::with_capacity(steps / substeps * n),
        qdd_true: Vec::with_capacity(steps / substeps * n),
    };
    // Computed torque: the tracking error obeys e'' + kd e' + kp e = 0 whatever the inertia.
    let (kp, kd) = (100.0, 20.0);
    for k in 0..steps {
        let t = k as f64 * dt;
        let (qr, qdr, qddr) = reference(t);
        let (q, qd) = (sim.q().to_vec(), sim.qd().to_vec());
        let qdd_cmd: Vec<f64> = (0..n)
            .map(|j| qddr[j] + kp * (qr[j] - q[j]) + kd * (qdr[j] - qd[j]))
            .collect();
        let tau = rnea(&model, &mut data, &q, &qd, &qdd_cmd)
            .as_slice()
            .to_vec();
        let s = sim.step(&tau).unwrap();
        if k % substeps != 0 {
            continue;
        }
        let s = s.clone();
        log.t.push((k / substeps) as f64 / spec.rate_hz);
        log.q.extend(&s.q);
        log.qd.extend(&s.qd);
        log.tau.extend(&s.tau);
        log.qdd_true.extend(sim.true_qdd());
    }
    log
}

/// RMS of `est - truth` over all entries divided by the RMS of `truth`.
pub fn relative_rms(est: &[f64], truth: &[f64]) -> f64 {
    let e: f64 = est.iter().zip(truth).map(|(a, b)| (a - b).powi(2)).sum();
    let t: f64 = truth.iter().map(|b| b * b).sum();
    (e / t).sqrt()
}
