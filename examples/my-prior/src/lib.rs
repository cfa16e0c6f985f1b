//! A crate of one's own on top of delan: a physics prior ([`armature`]), a model kind
//! ([`ridge`]) and a robot ([`three_link`]), registered in one [`Catalog`] that the crate's
//! own `delan` command line (`my-delan`, `src/main.rs`) hands to every command:
//!
//! ```no_run
//! fn main() -> anyhow::Result<()> {
//!     delan_bench::main_with(my_prior::catalog()?)
//! }
//! ```
//!
//! so `my-delan train --prior armature`, `my-delan train --model ridge`,
//! `my-delan online --robot three-link --prior armature`, `my-delan dynamics --robot
//! three-link` and `my-delan reproduce --profile FILE` with `extra_priors = ["armature"]`
//! all find them. `tests/commands.rs` runs each.
use delan_control::Catalog;

pub mod armature;
pub mod ridge;
pub mod three_link;

/// delan's shipped catalog plus this crate's prior, model kind and robot.
pub fn catalog() -> delan_control::Result<Catalog> {
    let mut catalog = Catalog::builtin();
    catalog.register_prior(armature::ENTRY)?;
    catalog.register_model(ridge::ENTRY)?;
    catalog.register_robot(three_link::robot())?;
    Ok(catalog)
}
