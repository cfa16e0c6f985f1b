//! The prior conformance kit on the example crate's prior (`examples/custom_prior.rs`, Rayleigh
//! damping with its own compiled path), without the example's training run.
use delan::core::prior::{check, Check, CheckOptions, Registry};

#[allow(dead_code)] // the example's `main` is not called here
#[path = "../examples/custom_prior.rs"]
mod custom_prior;

#[test]
fn the_example_prior_passes_the_conformance_kit() {
    let mut registry = Registry::core();
    registry.register(custom_prior::ENTRY).unwrap();
    let report = check(&custom_prior::ENTRY, &registry, &CheckOptions::default())
        .unwrap_or_else(|e| panic!("{e}"));
    println!("{report}");
    // Its compiled path is checked, not skipped; its damping is a non-conservative part.
    for c in [
        Check::CompiledF64,
        Check::CompiledF32,
        Check::Coriolis,
        Check::Gravity,
        Check::WeightGradients,
        Check::SaveReload,
        Check::Decomposition,
    ] {
        assert_eq!(
            report.row(c).outcome,
            delan::core::prior::check::Outcome::Passed,
            "{c}"
        );
    }
}
