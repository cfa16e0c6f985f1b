//! The prior conformance kit on this crate's prior: one call checks the armature prior's
//! forces and weight gradients against finite differences, its save / reload, and its
//! compiled real-time path against its candle path (f64 and f32).
use delan_core::prior::check::Outcome;
use delan_core::prior::{check, Check, CheckOptions};

#[test]
fn the_armature_prior_passes_the_conformance_kit() {
    let catalog = my_prior::catalog().unwrap();
    let report = check(
        &my_prior::armature::ENTRY,
        &catalog.registry,
        &CheckOptions::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    println!("{report}");
    // Nothing skipped: it has a mass matrix, a potential and a compiled path.
    for c in Check::ALL {
        assert_eq!(report.row(c).outcome, Outcome::Passed, "{c}");
    }
}
