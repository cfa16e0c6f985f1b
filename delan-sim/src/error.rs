//! The one error type of the crate.
use std::path::PathBuf;

/// Everything that can go wrong in `delan-sim`: loading a robot, building a model, driving the
/// simulator. Bad user input (files, names, states) always ends up here, never in a panic.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The URDF file could not be read (missing, unreadable, not UTF-8).
    #[error("cannot read URDF file {path}: {source}")]
    Io {
        /// The file that was asked for.
        path: PathBuf,
        /// What the operating system said.
        #[source]
        source: std::io::Error,
    },
    /// The text is not well-formed XML or does not have the shape of a URDF.
    #[error("URDF XML error: {0}")]
    Xml(String),
    /// Elements are nested deeper than the parser may recurse.
    #[error("URDF XML nests elements {found} deep, more than the limit of {limit}")]
    XmlTooDeep {
        /// The deepest nesting allowed.
        limit: usize,
        /// The deepest nesting found.
        found: usize,
    },
    /// The URDF has more joints than the loader accepts ([`crate::urdf::MAX_JOINTS`]).
    #[error("URDF has {found} joints, more than the limit of {limit}")]
    TooManyJoints {
        /// The most joints allowed.
        limit: usize,
        /// The joints found (fixed ones included).
        found: usize,
    },
    /// A moving joint follows another through `<mimic>`; coupled joints are not modelled.
    #[error("joint `{joint}` mimics joint `{mimicked}`; mimic (coupled) joints are not supported: lock one of them")]
    MimicJoint {
        /// The joint with the `<mimic>` tag.
        joint: String,
        /// The joint it follows.
        mimicked: String,
    },
    /// A joint has a `type` that URDF does not define.
    #[error("joint `{joint}` has unknown type `{kind}`")]
    UnknownJointType {
        /// Joint name.
        joint: String,
        /// The type string found in the file.
        kind: String,
    },
    /// A joint type that URDF defines but this crate does not model (floating, planar,
    /// spherical).
    #[error("joint `{joint}` has type `{kind}`, which is not supported (only revolute, continuous, prismatic and fixed)")]
    UnsupportedJointType {
        /// Joint name.
        joint: String,
        /// The type string.
        kind: String,
    },
    /// A joint names a parent link that the URDF does not define.
    #[error("joint `{joint}` names parent link `{link}`, which does not exist")]
    MissingParent {
        /// Joint name.
        joint: String,
        /// The missing link.
        link: String,
    },
    /// A joint names a child link that the URDF does not define.
    #[error("joint `{joint}` names child link `{link}`, which does not exist")]
    MissingChild {
        /// Joint name.
        joint: String,
        /// The missing link.
        link: String,
    },
    /// The joints do not form a tree: following parents from `link` comes back to it, or a
    /// link is the child of more than one joint.
    #[error("the joints do not form a tree: cycle through link `{link}`")]
    JointCycle {
        /// A link on the cycle (or with more than one parent joint).
        link: String,
    },
    /// No base link could be chosen: none, or several, links have no parent joint.
    #[error("cannot choose a base link: {0}")]
    NoBaseLink(String),
    /// The requested base link does not exist.
    #[error("base link `{0}` does not exist")]
    UnknownBaseLink(String),
    /// A joint to lock was named that the URDF does not have.
    #[error("cannot lock joint `{0}`: no such joint")]
    UnknownLockedJoint(String),
    /// A link carried by a moving joint has no mass, neither itself nor through the links it
    /// carries, so the joint's acceleration is undefined.
    #[error("link `{link}` is moved by joint `{joint}` but carries no mass")]
    MasslessLink {
        /// Link name.
        link: String,
        /// The moving joint that carries it.
        joint: String,
    },
    /// A link has negative mass.
    #[error("link `{link}` has negative mass {mass}")]
    NegativeMass {
        /// Link name.
        link: String,
        /// The mass found.
        mass: f64,
    },
    /// A link's rotational inertia (about its centre of mass) is not symmetric positive
    /// definite.
    #[error(
        "inertia tensor of link `{link}` is not positive definite (principal moments {moments:?})"
    )]
    InertiaNotPositiveDefinite {
        /// Link name.
        link: String,
        /// Principal moments of inertia, ascending.
        moments: [f64; 3],
    },
    /// A link's principal moments violate the triangle inequality `I1 + I2 >= I3`, which every
    /// physical mass distribution satisfies.
    #[error("inertia tensor of link `{link}` violates the triangle inequality (principal moments {moments:?})")]
    InertiaTriangleInequality {
        /// Link name.
        link: String,
        /// Principal moments of inertia, ascending.
        moments: [f64; 3],
    },
    /// A number in the URDF that must be finite (or a joint axis that must be non-zero) is not.
    #[error("invalid value in `{element}`: {reason}")]
    InvalidValue {
        /// The element (joint or link name) that holds it.
        element: String,
        /// What is wrong.
        reason: String,
    },
    /// A vector has the wrong length for the model.
    #[error("{what} has length {got}, the model needs {expected}")]
    DimensionMismatch {
        /// Which argument.
        what: &'static str,
        /// What the model needs.
        expected: usize,
        /// What was passed.
        got: usize,
    },
    /// A value passed to (or produced by) the simulator is NaN or infinite.
    #[error("{what} is not finite")]
    NonFinite {
        /// Which quantity.
        what: &'static str,
    },
    /// A simulator or model setting is out of range.
    #[error("invalid setting: {0}")]
    InvalidSetting(String),
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
