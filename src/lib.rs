//! Deep Lagrangian Networks in Rust: the model ([`core`]), the rigid-body simulator
//! ([`sim`]) and the online-learning control loop ([`control`]) under one name.
//!
//! This facade crate also holds the tests that cross crate boundaries (the repository's
//! top-level `tests/`): each crate's own tests check it against independent references, but
//! only here do the crates meet as a user combines them. `tests/pipeline.rs` runs the whole
//! chain (simulate and record, load the recording, train, save, reload, compile the
//! predictor, control with it); `tests/analytic_model.rs` pins delan-core's metrics to
//! delan-sim's exact dynamics; `tests/real_data.rs` imports a simulated robot's CSV log;
//! `tests/fuzz.rs` feeds damaged files to every loader.
//!
//! ```
//! // The exact inverse dynamics of the bundled two-link arm at rest: gravity alone.
//! let catalog = delan::control::Catalog::builtin();
//! let model = catalog.robot("two-link")?.model()?;
//! let mut data = delan::sim::Data::new(&model);
//! let tau = delan::sim::rnea(&model, &mut data, &[0.3, 0.2], &[0.0; 2], &[0.0; 2]).clone();
//! let g = delan::sim::gravity(&model, &mut data, &[0.3, 0.2]);
//! assert!((tau[0] - g[0]).abs() < 1e-12 && (tau[1] - g[1]).abs() < 1e-12);
//! # Ok::<(), anyhow::Error>(())
//! ```
pub use delan_control as control;
pub use delan_core as core;
pub use delan_sim as sim;
