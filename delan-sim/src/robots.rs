//! The URDFs shipped with the crate. The robots built on them (name, loading options, gains,
//! learner, trajectories, plant presets) are `delan_control::robots`, one file per robot.
//!
//! ```
//! use delan_sim::{model_from_str, robots, UrdfOptions};
//! let wam = model_from_str(robots::WAM7_URDF, &UrdfOptions::new()).unwrap();
//! assert_eq!(wam.nv(), 7);
//! ```

/// URDF of the 2-dof planar arm that generated the character dataset (links 3.27 m, meant
/// for gravity 9.81).
pub const TWO_LINK_URDF: &str = include_str!("../robots/two_link_arm.urdf");
/// URDF of the same arm with 1 m links, meant for gravity 3.0.
pub const TWO_LINK_G3_URDF: &str = include_str!("../robots/two_link_arm_g3.urdf");
/// URDF of the 7-dof Barrett WAM (with wrist, no hand).
pub const WAM7_URDF: &str = include_str!("../robots/wam7.urdf");
/// URDF of the 7-dof Franka Emika Panda arm with hand, its finger joints fixed at 0.
pub const PANDA_URDF: &str = include_str!("../robots/panda_arm.urdf");
