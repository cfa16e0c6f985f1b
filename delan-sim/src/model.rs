//! The constant description of a robot: a kinematic tree of 1-dof joints with rigid bodies.
//!
//! Built once (from URDF, see [`crate::urdf`]) and never changed by the algorithms; all the
//! scratch space lives in [`crate::Data`]. Bodies are numbered in depth-first order with the
//! fixed base (the "universe") as body 0, so a parent always comes before its children and one
//! forward sweep / one backward sweep over `1..=nv` is a tree traversal. Joint `k` (and the
//! coordinate `q[k]`) moves body `k + 1`.
use crate::spatial::{ArticulatedInertia, Force, Inertia, Mat3, Motion, Se3, Vec3};

/// A joint axis in the joint frame. The coordinate axes get their own variants because a
/// rotation about them costs a third of a general one and the motion subspace is a single
/// component.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Axis {
    /// `+x`.
    X,
    /// `+y`.
    Y,
    /// `+z`.
    Z,
    /// Any other unit vector.
    Other(Vec3),
}

impl Axis {
    /// Classifies a unit vector.
    pub fn from_unit(a: Vec3) -> Axis {
        if a == Vec3::x() {
            Axis::X
        } else if a == Vec3::y() {
            Axis::Y
        } else if a == Vec3::z() {
            Axis::Z
        } else {
            Axis::Other(a)
        }
    }

    /// The unit vector.
    #[inline(always)]
    pub fn vector(&self) -> Vec3 {
        match self {
            Axis::X => Vec3::x(),
            Axis::Y => Vec3::y(),
            Axis::Z => Vec3::z(),
            Axis::Other(a) => *a,
        }
    }

    /// `a . x`.
    #[inline(always)]
    pub fn dot(&self, x: &Vec3) -> f64 {
        match self {
            Axis::X => x.x,
            Axis::Y => x.y,
            Axis::Z => x.z,
            Axis::Other(a) => a.dot(x),
        }
    }

    /// `R Rot(a, theta)` given `(sin theta, cos theta)`; Rodrigues' formula
    /// `Rot = c I + s [a]_x + (1 - c) a a^T` for a general axis.
    #[inline(always)]
    pub fn rotate(&self, r: &Mat3, s: f64, c: f64) -> Mat3 {
        let c0 = r.column(0).into_owned();
        let c1 = r.column(1).into_owned();
        let c2 = r.column(2).into_owned();
        match self {
            Axis::X => Mat3::from_columns(&[c0, c1 * c + c2 * s, c2 * c - c1 * s]),
            Axis::Y => Mat3::from_columns(&[c0 * c - c2 * s, c1, c0 * s + c2 * c]),
            Axis::Z => Mat3::from_columns(&[c0 * c + c1 * s, c1 * c - c0 * s, c2]),
            Axis::Other(a) => {
                let t = 1.0 - c;
                let rot = Mat3::new(
                    c + t * a.x * a.x,
                    t * a.x * a.y - s * a.z,
                    t * a.x * a.z + s * a.y,
                    t * a.x * a.y + s * a.z,
                    c + t * a.y * a.y,
                    t * a.y * a.z - s * a.x,
                    t * a.x * a.z - s * a.y,
                    t * a.y * a.z + s * a.x,
                    c + t * a.z * a.z,
                );
                r * rot
            }
        }
    }
}

/// The kind of a 1-dof joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, with position limits.
    Revolute,
    /// Rotation about the axis without limits (the angle is one coordinate, unwrapped).
    Continuous,
    /// Translation along the axis.
    Prismatic,
}

/// One moving joint and the body it carries.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// URDF joint name.
    pub name: String,
    /// URDF name of the child link (the body this joint moves).
    pub link: String,
    /// Revolute, continuous or prismatic.
    pub kind: JointKind,
    /// Unit axis in the joint frame.
    pub axis: Axis,
    /// Body index of the parent (0 is the fixed base).
    pub parent: usize,
    /// Placement of the joint frame in the parent body frame at `q = 0` (URDF origin, composed
    /// with any fixed joints merged in between).
    pub placement: Se3,
    /// Lower position limit (`-inf` for continuous joints).
    pub lower: f64,
    /// Upper position limit (`+inf` for continuous joints).
    pub upper: f64,
    /// Effort limit (URDF `<limit effort>`), 0 when absent.
    pub effort: f64,
    /// Velocity limit (URDF `<limit velocity>`), 0 when absent.
    pub velocity: f64,
    /// Viscous friction coefficient (URDF `<dynamics damping>`), N m s / rad or N s / m.
    pub damping: f64,
    /// Coulomb friction (URDF `<dynamics friction>`), N m or N.
    pub friction: f64,
}

impl Joint {
    /// Whether the joint rotates (revolute or continuous).
    #[inline(always)]
    pub fn is_rotational(&self) -> bool {
        !matches!(self.kind, JointKind::Prismatic)
    }

    /// `parentMchild(q) = placement * X_J(q)`, with `X_J` the rotation about (or translation
    /// along) the axis by `q`.
    #[inline(always)]
    pub fn transform(&self, q: f64) -> Se3 {
        if self.is_rotational() {
            let (s, c) = q.sin_cos();
            Se3 {
                rotation: self.axis.rotate(&self.placement.rotation, s, c),
                translation: self.placement.translation,
            }
        } else {
            let d = crate::spatial::r_mul(&self.placement.rotation, &self.axis.vector());
            Se3 {
                rotation: self.placement.rotation,
                translation: self.placement.translation + d * q,
            }
        }
    }

    /// The joint motion `S qd`: `(0, a qd)` for rotation, `(a qd, 0)` for translation.
    #[inline(always)]
    pub fn motion(&self, qd: f64) -> Motion {
        let a = self.axis.vector() * qd;
        if self.is_rotational() {
            Motion {
                linear: Vec3::zeros(),
                angular: a,
            }
        } else {
            Motion {
                linear: a,
                angular: Vec3::zeros(),
            }
        }
    }

    /// `S^T f`: the generalised force of a spatial force on this joint.
    #[inline(always)]
    pub fn project(&self, f: &Force) -> f64 {
        if self.is_rotational() {
            self.axis.dot(&f.angular)
        } else {
            self.axis.dot(&f.linear)
        }
    }

    /// `v × (S qd)`.
    #[inline(always)]
    pub(crate) fn cross(&self, v: &Motion, qd: f64) -> Motion {
        let a = self.axis.vector();
        if self.is_rotational() {
            v.cross_angular(&a, qd)
        } else {
            v.cross_linear(&a, qd)
        }
    }

    /// `Y S` for a rigid-body inertia.
    #[inline(always)]
    pub(crate) fn inertia_s(&self, y: &Inertia) -> Force {
        let a = self.axis.vector();
        if self.is_rotational() {
            y.mul_angular(&a)
        } else {
            y.mul_linear(&a)
        }
    }

    /// `Y S` for an articulated-body inertia.
    #[inline(always)]
    pub(crate) fn articulated_s(&self, y: &ArticulatedInertia) -> Force {
        let a = self.axis.vector();
        if self.is_rotational() {
            y.mul_angular(&a)
        } else {
            y.mul_linear(&a)
        }
    }
}

/// A named frame attached to a body: every URDF link (also those merged away by fixed joints)
/// is one, so task-space points such as a tool tip can be placed.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// URDF link name.
    pub name: String,
    /// Body index it is attached to (0 is the fixed base).
    pub body: usize,
    /// Placement of the frame in the body frame.
    pub placement: Se3,
}

/// A robot: kinematic tree, body inertias, named frames and gravity. Constant once built.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    pub(crate) name: String,
    pub(crate) base_link: String,
    pub(crate) joints: Vec<Joint>,
    /// Body inertias in body frames, index 0 the fixed base (whatever mass is rigidly attached
    /// to the base; it never moves, so no algorithm reads it).
    pub(crate) inertias: Vec<Inertia>,
    pub(crate) frames: Vec<Frame>,
    pub(crate) gravity: Vec3,
}

impl Model {
    /// Number of joints (= degrees of freedom = length of `q`, `qd`, `tau`).
    #[inline(always)]
    pub fn nv(&self) -> usize {
        self.joints.len()
    }

    /// Robot name from the URDF.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The link used as the fixed base.
    pub fn base_link(&self) -> &str {
        &self.base_link
    }

    /// The moving joints in coordinate order.
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// The joint names in coordinate order.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    /// Coordinate index of a joint by name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Body inertias in body frames; index 0 is the fixed base, index `k + 1` the body moved
    /// by joint `k`.
    pub fn inertias(&self) -> &[Inertia] {
        &self.inertias
    }

    /// All named frames (one per URDF link of the tree).
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// Index of a frame by name.
    pub fn frame_index(&self, name: &str) -> Option<usize> {
        self.frames.iter().position(|f| f.name == name)
    }

    /// Gravity acceleration in the base frame (default `(0, 0, -9.81)`).
    pub fn gravity(&self) -> Vec3 {
        self.gravity
    }

    /// The same model under another gravity vector.
    pub fn with_gravity(mut self, gravity: Vec3) -> Model {
        self.gravity = gravity;
        self
    }

    /// Total mass of the moving bodies.
    pub fn moving_mass(&self) -> f64 {
        self.inertias[1..].iter().map(|y| y.mass).sum()
    }

    /// Lower position limits in coordinate order.
    pub fn lower_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.lower).collect()
    }

    /// Upper position limits in coordinate order.
    pub fn upper_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.upper).collect()
    }

    /// `Ok` when `x` has length `nv`, else a [`crate::Error::DimensionMismatch`] naming `what`.
    pub fn check_len(&self, what: &'static str, x: &[f64]) -> crate::Result<()> {
        if x.len() == self.nv() {
            Ok(())
        } else {
            Err(crate::Error::DimensionMismatch {
                what,
                expected: self.nv(),
                got: x.len(),
            })
        }
    }
}
