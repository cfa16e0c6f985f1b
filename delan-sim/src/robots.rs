//! The robots shipped with the crate, loadable by name.
use crate::error::{Error, Result};
use crate::model::Model;
use crate::spatial::Vec3;
use crate::urdf::{model_from_str, UrdfOptions};

/// URDF of the 2-dof planar arm that generated the character dataset (links 3.27 m, gravity
/// 9.81).
pub const TWO_LINK_URDF: &str = include_str!("../robots/two_link_arm.urdf");
/// URDF of the same arm with 1 m links, meant for gravity 3.0.
pub const TWO_LINK_G3_URDF: &str = include_str!("../robots/two_link_arm_g3.urdf");
/// URDF of the 7-dof Barrett WAM (with wrist, no hand).
pub const WAM7_URDF: &str = include_str!("../robots/wam7.urdf");
/// URDF of the 7-dof Franka Emika Panda arm with hand.
pub const PANDA_URDF: &str = include_str!("../robots/panda_arm.urdf");

/// The names [`load`] accepts.
pub const NAMES: [&str; 4] = ["two-link", "two-link-g3", "wam7", "panda"];

/// URDF text and loading options of a bundled robot. Underscores count as hyphens
/// (`two_link` = `two-link`).
///
/// - `two-link`: gravity `(0, 0, -9.81)`;
/// - `two-link-g3`: gravity `(0, 0, -3.0)`;
/// - `wam7`: gravity `(0, 0, -9.81)`;
/// - `panda`: gravity `(0, 0, -9.81)`, finger joints locked at 0 if the URDF has them moving.
pub fn urdf(name: &str) -> Result<(&'static str, UrdfOptions)> {
    let key = name.trim().to_ascii_lowercase().replace('_', "-");
    let options = UrdfOptions::new();
    Ok(match key.as_str() {
        "two-link" => (TWO_LINK_URDF, options),
        "two-link-g3" => (TWO_LINK_G3_URDF, options.gravity(Vec3::new(0.0, 0.0, -3.0))),
        "wam7" => (WAM7_URDF, options),
        "panda" | "panda-arm" => (
            PANDA_URDF,
            options
                .lock_if_present("panda_finger_joint1")
                .lock_if_present("panda_finger_joint2"),
        ),
        _ => {
            return Err(Error::UnknownRobot {
                name: name.to_string(),
                known: NAMES.join(", "),
            })
        }
    })
}

/// The [`Model`] of a bundled robot by name (see [`urdf`] for the names and settings).
pub fn load(name: &str) -> Result<Model> {
    let (text, options) = urdf(name)?;
    model_from_str(text, &options)
}
