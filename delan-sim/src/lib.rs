//! Rigid-body dynamics from URDF, built the way Pinocchio is: a constant [`Model`] and a
//! preallocated [`Data`] workspace, one algorithm per file, no allocation after `Data::new`.
//!
//! ```
//! use delan_sim::{model_from_str, robots, Data, rnea, crba, aba, UrdfOptions};
//! let model = model_from_str(robots::WAM7_URDF, &UrdfOptions::new()).unwrap();
//! let mut data = Data::new(&model);
//! let q = [0.1; 7];
//! let qd = [0.2; 7];
//! let qdd = [0.3; 7];
//! let tau = rnea(&model, &mut data, &q, &qd, &qdd).clone();
//! let back = aba(&model, &mut data, &q, &qd, tau.as_slice());
//! assert!((back[3] - 0.3).abs() < 1e-9);
//! let m = crba(&model, &mut data, &q);
//! assert!(m[(0, 0)] > 0.0);
//! ```
//!
//! Equation of motion: `M(q) qdd + c(q, qd) + g(q) = tau` ([`crba`], [`coriolis`],
//! [`gravity`], their sum [`nonlinear_effects`], inverse dynamics [`rnea`], forward dynamics
//! [`aba`]). Friction ([`friction`]) is a separate term that the [`Simulator`] adds.
//!
//! Conventions and limits:
//! - Fixed base at the URDF root link (or the link named in [`UrdfOptions::base_link`]);
//!   links attached by fixed or locked joints are merged into their parent body.
//! - Coordinates are numbered depth-first in file order, one per revolute, continuous or
//!   prismatic joint. A continuous joint is one unwrapped angle (Pinocchio uses
//!   `(cos, sin)` there, so its `nq` differs).
//! - Body frames are the URDF child-link frames turned so the joint axis is `+z`; the named
//!   [`Frame`]s keep the URDF link frames.
//! - A moving joint with a `<mimic>` tag is refused ([`Error::MimicJoint`]): coupled joints
//!   are not modelled (lock it, or the joint it follows, to load the rest). Position limits
//!   are stored but not enforced by the simulator.
//! - XML nested deeper than [`urdf::MAX_XML_DEPTH`] is refused before the URDF parser (which
//!   recurses) sees it, and so is a URDF with more than [`urdf::MAX_JOINTS`] joints.
//! - Spatial vectors are `(linear, angular)` as in Pinocchio; SI units, gravity
//!   `(0, 0, -9.81)` unless set.
#![warn(missing_docs)]

pub mod algorithms;
pub mod cases;
pub mod data;
pub mod error;
pub mod friction;
pub mod model;
pub mod robots;
pub mod simulator;
pub mod spatial;
mod trig;
pub mod urdf;

pub use algorithms::aba::aba;
pub use algorithms::crba::crba;
pub use algorithms::energy::{kinetic_energy, potential_energy, total_energy};
pub use algorithms::gravity::gravity;
pub use algorithms::kinematics::{
    forward_kinematics, forward_kinematics_velocity, frame_placement, update_frame_placements,
};
pub use algorithms::rnea::{coriolis, nonlinear_effects, rnea};
pub use data::Data;
pub use error::{Error, Result};
pub use friction::{Friction, Stribeck};
pub use model::{Frame, Joint, JointKind, LinkInertial, Model};
pub use simulator::{Integrator, Sample, SensorNoise, Simulator, SimulatorConfig};
pub use spatial::{Force, Inertia, Motion, Se3};
pub use urdf::{model_from_file, model_from_str, UrdfOptions};
