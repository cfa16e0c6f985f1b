//! The prior conformance kit (`delan_core::prior::check`) on every shipped prior, and the
//! kit itself: a prior whose compiled real-time path is wrong must fail it, naming the
//! check, and a prior without a compiled path is reported as skipped, not passed silently.
use candle_core::Tensor;
use delan_core::prior::check::{run, Outcome};
use delan_core::prior::{
    check, friction, Check, CheckOptions, CheckReport, Forces, HeadSpec, NetworkSpec, ParamStage,
    ParamStore, Penalty, Prior, PriorEntry, PriorInput, Properties, Registry, ScalarForces,
    ScalarInput, ScalarPrior,
};
use delan_core::{Error, MassMatrixConfig, PriorConfig};
use serde_json::json;

/// Runs the kit on a registered prior, printing the table (`--nocapture` shows it).
fn conforms(name: &str, config: Option<serde_json::Value>) -> CheckReport {
    let registry = Registry::core();
    let opts = CheckOptions {
        config,
        ..CheckOptions::default()
    };
    let report = check(registry.entry(name).unwrap(), &registry, &opts)
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    println!("{report}");
    for r in &report.rows {
        if let Some(w) = &r.worst {
            println!("  worst {}: {w}", r.check);
        }
    }
    report
}

fn outcome(report: &CheckReport, c: Check) -> &Outcome {
    &report.row(c).outcome
}

/// What every shipped prior must pass, not merely skip: all of them have a compiled path,
/// parameters, a checkpoint format and a decomposition.
fn assert_core_checks_ran(report: &CheckReport) {
    for c in [
        Check::MassSymmetric,
        Check::Inertia,
        Check::VelocityJacobian,
        Check::Decomposition,
        Check::WeightGradients,
        Check::SaveReload,
        Check::CompiledF64,
        Check::CompiledF32,
    ] {
        assert_eq!(
            outcome(report, c),
            &Outcome::Passed,
            "{}: {c}\n{report}",
            report.prior
        );
    }
}

#[test]
fn thesis_conforms() {
    let r = conforms("thesis", None);
    assert_core_checks_ran(&r);
    assert_eq!(outcome(&r, Check::MassPositiveDefinite), &Outcome::Passed);
    assert_eq!(outcome(&r, Check::Coriolis), &Outcome::Passed);
    // A free gravity head: nothing independent to compare it with, and the report says so.
    match outcome(&r, Check::Gravity) {
        Outcome::Skipped(why) => assert!(why.contains("no potential energy"), "{why}"),
        o => panic!("thesis gravity: {o:?}"),
    }
}

#[test]
fn energy_conforms() {
    let r = conforms("energy", None);
    assert_core_checks_ran(&r);
    for c in [Check::MassPositiveDefinite, Check::Coriolis, Check::Gravity] {
        assert_eq!(outcome(&r, c), &Outcome::Passed, "{c}");
    }
}

/// The structured Hamiltonian: M = (L L^T + eps I)^-1, its Coriolis term from Hamilton's
/// equations checked against the Christoffel form of its M, its gravity against dV/dq, its
/// compiled path (dense Cholesky of M^-1) against candle, and the weight gradients of the
/// combined loss through both solves.
///
/// The weight gradients are checked at a well-conditioned M^-1 (L_ii >= 0.5, so M <= 4).
/// At the default and the public HNN settings M reaches 1 / eps = 100 at the kit's
/// perturbed weights, and central differences of the loss cannot reach the kit's 1e-6:
/// at the kit's step 1e-6 cancellation in tau ~ M qdd leaves 2.4e-6, at 1e-5 truncation
/// (the solve's large third derivatives) 1.4e-4 (measured); every other check runs there.
#[test]
fn hamiltonian_conforms() {
    use delan_core::prior::hamiltonian::HamiltonianConfig;
    let registry = Registry::core();
    let run_with = |config: serde_json::Value, skip: Vec<Check>| -> CheckReport {
        let opts = CheckOptions {
            config: Some(config),
            skip,
            ..CheckOptions::default()
        };
        let r = check(registry.entry("hamiltonian").unwrap(), &registry, &opts)
            .unwrap_or_else(|e| panic!("hamiltonian: {e}"));
        println!("{r}");
        r
    };
    let conditioned = MassMatrixConfig {
        diag_offset: 0.5,
        ..MassMatrixConfig::default()
    };
    let r = run_with(json!({ "inverse_mass": conditioned }), Vec::new());
    assert_core_checks_ran(&r);
    for c in [Check::MassPositiveDefinite, Check::Coriolis, Check::Gravity] {
        assert_eq!(outcome(&r, c), &Outcome::Passed, "{c}");
    }
    // The public settings have eps = 0 (M^-1 = L L^T, L_ii >= 0.1): M reaches 100 and more,
    // and the compiled forward dynamics agree with candle's to 3.7e-10 there (measured; the
    // kit's limit is 1e-10), rounding amplified by the condition number of M^-1.
    for (inverse_mass, skip) in [
        (MassMatrixConfig::default(), vec![Check::WeightGradients]),
        (
            HamiltonianConfig::PUBLIC_HNN.inverse_mass,
            vec![Check::WeightGradients, Check::CompiledF64],
        ),
    ] {
        let r = run_with(json!({ "inverse_mass": inverse_mass }), skip.clone());
        for c in [
            Check::MassSymmetric,
            Check::MassPositiveDefinite,
            Check::Inertia,
            Check::Coriolis,
            Check::Gravity,
            Check::Decomposition,
            Check::SaveReload,
            Check::CompiledF64,
            Check::CompiledF32,
        ] {
            if !skip.contains(&c) {
                assert_eq!(outcome(&r, c), &Outcome::Passed, "{c}\n{r}");
            }
        }
    }
}

#[test]
fn friction_conforms() {
    let r = conforms("friction", None);
    assert_core_checks_ran(&r);
    assert_eq!(outcome(&r, Check::Gravity), &Outcome::Passed);
}

#[test]
fn friction_with_stribeck_and_offset_over_the_thesis_prior_conforms() {
    let r = conforms(
        "friction",
        Some(json!({
            // eps 0: the predictor's forward dynamics uses the network's own factor L.
            "base": PriorConfig::thesis(MassMatrixConfig {
                eps: 0.0,
                diag_offset: 0.05,
                ..MassMatrixConfig::default()
            }),
            "stribeck_velocity": 0.3,
            "offset": true,
            "coulomb_velocity": 0.1,
        })),
    );
    assert_core_checks_ran(&r);
    assert_eq!(r.config["offset"], json!(true));
    assert_eq!(r.config["base"]["name"], json!("thesis"));
}

#[test]
fn residual_conforms() {
    let r = conforms("residual", None);
    assert_core_checks_ran(&r);
    // nu(q, qd, qdd) is not affine in qdd: the inertia check runs on H qdd + c + g.
    assert!(
        r.row(Check::Inertia).notes[0].contains("not affine"),
        "{:?}",
        r.row(Check::Inertia).notes
    );
}

#[test]
fn blackbox_lagrangian_conforms() {
    let r = conforms("blackbox-lagrangian", None);
    assert_core_checks_ran(&r);
    // Its gravity is checked through the Lagrangian's integrability (dg/dq symmetric).
    assert_eq!(outcome(&r, Check::Gravity), &Outcome::Passed);
    // d2L/dqd2 is not positive definite by construction, and depends on qd.
    for c in [Check::MassPositiveDefinite, Check::Coriolis] {
        assert!(matches!(outcome(&r, c), Outcome::Skipped(_)), "{c}");
    }
}

/// The black-box Hamiltonian: its torque is the Euler-Lagrange torque of the Legendre dual
/// L(q, qd) = p^T qd - H(q, p), so the Lagrangian checks hold as for the black-box
/// Lagrangian, and its compiled path (Newton's steps over the predictor's network passes)
/// answers as the candle code in f64 and f32.
#[test]
fn blackbox_hamiltonian_conforms() {
    let r = conforms("blackbox-hamiltonian", None);
    for c in [
        Check::MassSymmetric,
        Check::Inertia,
        Check::VelocityJacobian,
        Check::Gravity,
        Check::Decomposition,
        Check::WeightGradients,
        Check::SaveReload,
        Check::CompiledF64,
        Check::CompiledF32,
    ] {
        assert_eq!(outcome(&r, c), &Outcome::Passed, "{c}\n{r}");
    }
    for c in [Check::MassPositiveDefinite, Check::Coriolis] {
        assert!(matches!(outcome(&r, c), Outcome::Skipped(_)), "{c}\n{r}");
    }
}

/// A newly shipped prior must get a test above.
#[test]
fn every_shipped_prior_has_a_conformance_test() {
    assert_eq!(
        Registry::core().names(),
        [
            "blackbox-hamiltonian",
            "blackbox-lagrangian",
            "energy",
            "friction",
            "hamiltonian",
            "residual",
            "thesis"
        ]
    );
}

/// The friction prior with a fault in its compiled scalar path only: the friction part is
/// multiplied by `fault_scale` (-1: a sign error). The candle path, checkpoints and
/// gradients are the friction prior's own.
#[derive(Debug)]
struct FaultyFriction {
    inner: Box<dyn Prior>,
    scale: f64,
}

impl Prior for FaultyFriction {
    fn name(&self) -> &str {
        "faulty-friction"
    }
    fn config(&self) -> serde_json::Value {
        let mut c = self.inner.config();
        c["fault_scale"] = json!(self.scale);
        c
    }
    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        self.inner.heads(n)
    }
    fn networks(&self, n: usize) -> Vec<NetworkSpec> {
        self.inner.networks(n)
    }
    fn register(&mut self, store: &mut ParamStore<'_>) -> delan_core::Result<()> {
        self.inner.register(store)
    }
    fn stages(&self) -> Vec<ParamStage> {
        self.inner.stages()
    }
    fn penalty(&self, f: &Forces) -> delan_core::Result<Option<Penalty>> {
        self.inner.penalty(f)
    }
    fn non_conservative(&self) -> Vec<&'static str> {
        self.inner.non_conservative()
    }
    fn forces(&self, x: &PriorInput<'_>) -> delan_core::Result<Forces> {
        self.inner.forces(x)
    }
    fn mass_matrix(&self, x: &PriorInput<'_>) -> delan_core::Result<Tensor> {
        self.inner.mass_matrix(x)
    }
    fn properties(&self) -> Properties {
        self.inner.properties()
    }
    fn potential_energy(&self, x: &PriorInput<'_>) -> delan_core::Result<Option<Tensor>> {
        self.inner.potential_energy(x)
    }
    fn compile(&self, n: usize) -> delan_core::Result<Option<Box<dyn ScalarPrior>>> {
        let scale = self.scale;
        Ok(self
            .inner
            .compile(n)?
            .map(|inner| Box::new(ScaledFriction { inner, scale }) as Box<dyn ScalarPrior>))
    }
}

#[derive(Clone, Debug)]
struct ScaledFriction {
    inner: Box<dyn ScalarPrior>,
    scale: f64,
}

impl ScalarPrior for ScaledFriction {
    fn boxed_clone(&self) -> Box<dyn ScalarPrior> {
        Box::new(self.clone())
    }
    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        self.inner.forces(x, out);
        for v in &mut out.parts[0] {
            *v *= self.scale;
        }
    }
    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]) {
        self.inner.mass_matrix(x, h)
    }
    fn mass_factor(&mut self, x: &ScalarInput<'_>, l: &mut [f64]) -> bool {
        self.inner.mass_factor(x, l)
    }
    fn potential_energy(&mut self, x: &ScalarInput<'_>) -> Option<f64> {
        self.inner.potential_energy(x)
    }
}

const FAULTY: PriorEntry = PriorEntry {
    name: "faulty-friction",
    about: "the friction prior with a scaled friction term on its compiled path (test)",
    default_config: || {
        let mut c = (friction::ENTRY.default_config)();
        c["fault_scale"] = json!(-1.0);
        c
    },
    build: |v, registry| {
        let mut v = v.clone();
        let scale = v
            .as_object_mut()
            .and_then(|o| o.remove("fault_scale"))
            .and_then(|s| s.as_f64())
            .unwrap_or(-1.0);
        Ok(Box::new(FaultyFriction {
            inner: (friction::ENTRY.build)(&v, registry)?,
            scale,
        }))
    },
};

#[test]
fn a_wrong_compiled_path_fails_the_kit_naming_the_check() {
    let mut registry = Registry::core();
    registry.register(FAULTY).unwrap();
    // A sign error in the friction, and a friction 0.1 % too large.
    for scale in [-1.0, 1.001] {
        let opts = CheckOptions {
            config: Some(json!({ "fault_scale": scale })),
            ..CheckOptions::default()
        };
        let e = check(&FAULTY, &registry, &opts).unwrap_err();
        let msg = e.to_string();
        let Error::Conformance { prior, report, .. } = e else {
            panic!("not a conformance failure: {msg}");
        };
        assert_eq!(prior, "faulty-friction");
        assert!(
            msg.contains("prior 'faulty-friction' fails conformance check(s) compiled-f64"),
            "{msg}"
        );
        // The failure names the state and the quantity.
        assert!(
            msg.contains("state ") && msg.contains("compiled vs candle"),
            "{msg}"
        );
        let failed = report.failed();
        assert!(failed.contains(&Check::CompiledF64), "{scale}: {failed:?}");
        // Everything but the compiled path is the friction prior's, which conforms.
        assert!(
            failed
                .iter()
                .all(|c| matches!(c, Check::CompiledF64 | Check::CompiledF32)),
            "{scale}: {failed:?}\n{report}"
        );
        if scale == -1.0 {
            assert!(failed.contains(&Check::CompiledF32), "{report}");
        }
        println!("{msg}");
    }
    // The same wrapper without the fault passes.
    let opts = CheckOptions {
        config: Some(json!({ "fault_scale": 1.0 })),
        ..CheckOptions::default()
    };
    assert!(check(&FAULTY, &registry, &opts).is_ok());
}

/// The energy prior without a compiled path (the predictor falls back to candle).
#[derive(Debug)]
struct Uncompiled {
    inner: Box<dyn Prior>,
}

impl Prior for Uncompiled {
    fn name(&self) -> &str {
        "uncompiled"
    }
    fn config(&self) -> serde_json::Value {
        self.inner.config()
    }
    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        self.inner.heads(n)
    }
    fn forces(&self, x: &PriorInput<'_>) -> delan_core::Result<Forces> {
        self.inner.forces(x)
    }
    fn mass_matrix(&self, x: &PriorInput<'_>) -> delan_core::Result<Tensor> {
        self.inner.mass_matrix(x)
    }
    fn potential_energy(&self, x: &PriorInput<'_>) -> delan_core::Result<Option<Tensor>> {
        self.inner.potential_energy(x)
    }
}

const UNCOMPILED: PriorEntry = PriorEntry {
    name: "uncompiled",
    about: "the energy prior without a compiled path (test)",
    default_config: delan_core::prior::energy::ENTRY.default_config,
    build: |v, r| {
        Ok(Box::new(Uncompiled {
            inner: (delan_core::prior::energy::ENTRY.build)(v, r)?,
        }))
    },
};

#[test]
fn a_prior_without_a_compiled_path_is_reported_as_skipped_and_options_skip_checks() {
    // Not registered: the kit registers the entry in its own copy of the registry.
    let registry = Registry::core();
    let opts = CheckOptions {
        skip: vec![Check::WeightGradients],
        ..CheckOptions::default()
    };
    let r = check(&UNCOMPILED, &registry, &opts).unwrap();
    for c in [Check::CompiledF64, Check::CompiledF32] {
        match outcome(&r, c) {
            Outcome::Skipped(why) => assert!(why.contains("no compiled path"), "{why}"),
            o => panic!("{c}: {o:?}"),
        }
    }
    assert_eq!(
        outcome(&r, Check::WeightGradients),
        &Outcome::Skipped("left out by CheckOptions::skip".into())
    );
    assert_eq!(outcome(&r, Check::SaveReload), &Outcome::Passed);
    let table = r.to_string();
    assert!(
        table.contains("compiled-f64")
            && table.contains("skip")
            && table.contains("no compiled path"),
        "{table}"
    );
    // `run` returns the same report without turning failures into an error.
    assert_eq!(run(&UNCOMPILED, &registry, &opts).unwrap(), r);
}

/// The energy prior with faults in its candle path (no compiled path): a scaled Coriolis
/// term, a scaled gravity term, or a Coriolis term cut out of the autograd graph.
#[derive(Debug)]
struct Tampered {
    inner: Box<dyn Prior>,
    coriolis: f64,
    gravity: f64,
    detach_coriolis: bool,
}

impl Prior for Tampered {
    fn name(&self) -> &str {
        "tampered"
    }
    fn config(&self) -> serde_json::Value {
        let mut c = self.inner.config();
        c["coriolis_scale"] = json!(self.coriolis);
        c["gravity_scale"] = json!(self.gravity);
        c["detach_coriolis"] = json!(self.detach_coriolis);
        c
    }
    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        self.inner.heads(n)
    }
    fn forces(&self, x: &PriorInput<'_>) -> delan_core::Result<Forces> {
        let mut f = self.inner.forces(x)?;
        f.coriolis = f.coriolis.affine(self.coriolis, 0.0)?;
        if self.detach_coriolis {
            f.coriolis = f.coriolis.detach();
        }
        f.gravity = f.gravity.affine(self.gravity, 0.0)?;
        Ok(f)
    }
    fn mass_matrix(&self, x: &PriorInput<'_>) -> delan_core::Result<Tensor> {
        self.inner.mass_matrix(x)
    }
    fn potential_energy(&self, x: &PriorInput<'_>) -> delan_core::Result<Option<Tensor>> {
        self.inner.potential_energy(x)
    }
}

const TAMPERED: PriorEntry = PriorEntry {
    name: "tampered",
    about: "the energy prior with faults in its candle path (test)",
    default_config: || {
        let mut c = (delan_core::prior::energy::ENTRY.default_config)();
        c["coriolis_scale"] = json!(1.0);
        c["gravity_scale"] = json!(1.0);
        c["detach_coriolis"] = json!(false);
        c
    },
    build: |v, r| {
        let mut v = v.clone();
        let o = v.as_object_mut().expect("settings are an object");
        let mut take = |k: &str| o.remove(k).unwrap_or_else(|| panic!("{k}"));
        let (coriolis, gravity, detach) = (
            take("coriolis_scale").as_f64().unwrap(),
            take("gravity_scale").as_f64().unwrap(),
            take("detach_coriolis").as_bool().unwrap(),
        );
        Ok(Box::new(Tampered {
            inner: (delan_core::prior::energy::ENTRY.build)(&v, r)?,
            coriolis,
            gravity,
            detach_coriolis: detach,
        }))
    },
};

/// The finite-difference checks are references of their own, not the model's code again:
/// each fault fails exactly the checks that can see it.
#[test]
fn wrong_forces_and_broken_gradients_fail_the_finite_difference_checks() {
    let registry = Registry::core();
    for (fault, want) in [
        (json!({}), vec![]),
        (
            json!({"coriolis_scale": 1.01}),
            vec![Check::Coriolis, Check::VelocityJacobian],
        ),
        (json!({"gravity_scale": -1.0}), vec![Check::Gravity]),
        (
            json!({"detach_coriolis": true}),
            vec![Check::WeightGradients],
        ),
    ] {
        let opts = CheckOptions {
            config: Some(fault.clone()),
            ..CheckOptions::default()
        };
        let r = run(&TAMPERED, &registry, &opts).unwrap();
        assert_eq!(r.failed(), want, "{fault}\n{r}");
        if let Some(c) = want.first() {
            let msg = check(&TAMPERED, &registry, &opts).unwrap_err().to_string();
            assert!(msg.contains(c.name()) && msg.contains("tampered"), "{msg}");
        }
    }
}
