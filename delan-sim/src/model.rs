//! The constant description of a robot: a kinematic tree of 1-dof joints with rigid bodies.
//!
//! Built once (from URDF, see [`crate::urdf`]) and never changed by the algorithms; all the
//! scratch space lives in [`crate::Data`]. Bodies are numbered in depth-first order with the
//! fixed base (the "universe") as body 0, so a parent always comes before its children and one
//! forward sweep / one backward sweep over `1..=nv` is a tree traversal. Joint `k` (and the
//! coordinate `q[k]`) moves body `k + 1`.
//!
//! Body frames are the URDF child-link frames turned (about their origin, once, when the
//! model is built) so that the joint axis is the local `+z`. Every revolute joint is then a
//! rotation about `z` and every prismatic one a translation along `z`: the motion subspace is a
//! single coordinate, and each algorithm reads or writes one component where a general axis
//! would cost a 3-vector product. Named [`Frame`]s carry the URDF link frames unchanged.
//!
//! The URDF links' inertial parameters are kept as the file gives them ([`LinkInertial`]), so
//! they can be changed after loading ([`Model::set_link_inertial`],
//! [`Model::scale_link_inertias`]): the body inertias are then derived again by the same code,
//! in the same order, as when the model was built. That code (the link checks and the body
//! inertias) lives here, with the model it derives, and the URDF loader calls it: the model
//! depends on nothing of the loader.
use crate::error::{Error, Result};
use crate::spatial::{ArticulatedInertia, Force, Inertia, Mat3, Motion, Se3, Vec3};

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
    /// Unit joint axis as the URDF gives it, in the URDF joint frame (the body frame used by
    /// the algorithms has it as `+z`).
    pub axis: Vec3,
    /// Body index of the parent (0 is the fixed base).
    pub parent: usize,
    /// Placement of this joint's body frame in the parent body frame at `q = 0` (URDF origin,
    /// composed with any fixed joints merged in between and with the turns that put the joint
    /// axes on `z`).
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
    /// along) the local `z` axis by `q`.
    #[inline(always)]
    pub fn transform(&self, q: f64) -> Se3 {
        let r = &self.placement.rotation;
        let c2 = Vec3::new(r[(0, 2)], r[(1, 2)], r[(2, 2)]);
        if self.is_rotational() {
            let (s, c) = crate::trig::sin_cos(q);
            let c0 = Vec3::new(r[(0, 0)], r[(1, 0)], r[(2, 0)]);
            let c1 = Vec3::new(r[(0, 1)], r[(1, 1)], r[(2, 1)]);
            Se3 {
                rotation: nalgebra::Matrix3::from_columns(&[c0 * c + c1 * s, c1 * c - c0 * s, c2]),
                translation: self.placement.translation,
            }
        } else {
            Se3 {
                rotation: *r,
                translation: self.placement.translation + c2 * q,
            }
        }
    }

    /// The joint motion `S qd`: `(0, e_z qd)` for rotation, `(e_z qd, 0)` for translation.
    #[inline(always)]
    pub fn motion(&self, qd: f64) -> Motion {
        let a = Vec3::new(0.0, 0.0, qd);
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

    /// `v + S qd` (one component changes).
    #[inline(always)]
    pub(crate) fn add_motion(&self, v: &Motion, qd: f64) -> Motion {
        let mut out = *v;
        if self.is_rotational() {
            out.angular.z += qd;
        } else {
            out.linear.z += qd;
        }
        out
    }

    /// `S^T f`: the generalised force of a spatial force on this joint.
    #[inline(always)]
    pub fn project(&self, f: &Force) -> f64 {
        if self.is_rotational() {
            f.angular.z
        } else {
            f.linear.z
        }
    }

    /// `v × (S qd)`: for rotation `(v × e_z, w × e_z) qd`, for translation `(w × e_z qd, 0)`.
    #[inline(always)]
    pub(crate) fn cross(&self, v: &Motion, qd: f64) -> Motion {
        let ez_cross = |x: &Vec3| Vec3::new(x.y * qd, -x.x * qd, 0.0);
        if self.is_rotational() {
            Motion {
                linear: ez_cross(&v.linear),
                angular: ez_cross(&v.angular),
            }
        } else {
            Motion {
                linear: ez_cross(&v.angular),
                angular: Vec3::zeros(),
            }
        }
    }

    /// `Y S` for a rigid-body inertia: `(e_z × h, I_O e_z)` for rotation, `(m e_z, h × e_z)`
    /// for translation.
    #[inline(always)]
    pub(crate) fn inertia_s(&self, y: &Inertia) -> Force {
        let h = &y.first_moment;
        if self.is_rotational() {
            let i = &y.rotational;
            Force {
                linear: Vec3::new(-h.y, h.x, 0.0),
                angular: Vec3::new(i[(0, 2)], i[(1, 2)], i[(2, 2)]),
            }
        } else {
            Force {
                linear: Vec3::new(0.0, 0.0, y.mass),
                angular: Vec3::new(h.y, -h.x, 0.0),
            }
        }
    }

    /// `Y S` for an articulated-body inertia: the third column of the angular (rotation) or
    /// linear (translation) half of `Y`.
    #[inline(always)]
    pub(crate) fn articulated_s(&self, y: &ArticulatedInertia) -> Force {
        if self.is_rotational() {
            Force {
                linear: Vec3::new(y.b[(0, 2)], y.b[(1, 2)], y.b[(2, 2)]),
                angular: Vec3::new(y.c[(0, 2)], y.c[(1, 2)], y.c[(2, 2)]),
            }
        } else {
            Force {
                linear: Vec3::new(y.a[(0, 2)], y.a[(1, 2)], y.a[(2, 2)]),
                angular: Vec3::new(y.b[(2, 0)], y.b[(2, 1)], y.b[(2, 2)]),
            }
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

/// The inertial parameters of one URDF link as its `<inertial>` element states them: mass,
/// the rotational inertia about the centre of mass in the inertial frame, and that frame's
/// placement in the link frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkInertial {
    /// URDF link name.
    pub link: String,
    /// Whether the URDF gives the link an `<inertial>` element (without one it is massless).
    pub declared: bool,
    /// Mass, kg.
    pub mass: f64,
    /// Rotational inertia about the centre of mass, kg m^2: `[ixx, ixy, ixz, iyy, iyz, izz]`.
    pub inertia: [f64; 6],
    /// `<origin xyz>` of the inertial frame in the link frame, m.
    pub origin_xyz: [f64; 3],
    /// `<origin rpy>` of the inertial frame in the link frame, rad.
    pub origin_rpy: [f64; 3],
}

/// Where a URDF link's inertia goes: the body it is merged into, and its frame's placement in
/// that body's frame before the joint axes are turned onto `z`.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Attachment {
    /// Index into [`Model::link_inertials`].
    pub(crate) link: usize,
    pub(crate) body: usize,
    pub(crate) placement: Se3,
}

/// A robot: kinematic tree, body inertias, named frames and gravity. The algorithms never
/// change it; its link inertias can be changed through [`Model::set_link_inertial`] and
/// [`Model::scale_link_inertias`].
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
    /// Every URDF link's inertial parameters, in file order.
    pub(crate) links: Vec<LinkInertial>,
    /// The links of the tree in traversal order (the order their inertias are summed in).
    pub(crate) attachments: Vec<Attachment>,
    /// Per body, the turn of its frame that puts the joint axis on `z`.
    pub(crate) turns: Vec<Mat3>,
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

    /// The URDF links' inertial parameters in file order (also links outside the modelled
    /// tree, which carry no body).
    pub fn link_inertials(&self) -> &[LinkInertial] {
        &self.links
    }

    /// Replaces the inertial parameters of link `inertial.link` and derives the body
    /// inertias again. The same checks as at loading apply (finite, non-negative mass,
    /// positive definite tensor satisfying the triangle inequality, no moving body left
    /// without mass); on an error the model is unchanged.
    pub fn set_link_inertial(&mut self, inertial: LinkInertial) -> Result<()> {
        let Some(i) = self.links.iter().position(|l| l.link == inertial.link) else {
            return Err(crate::Error::InvalidValue {
                element: inertial.link.clone(),
                reason: format!("robot `{}` has no link of that name", self.name),
            });
        };
        let mut links = self.links.clone();
        links[i] = inertial;
        self.replace_links(links)
    }

    /// Multiplies each link's mass and rotational inertia (about its centre of mass) by
    /// `factor(link)`, called once per URDF link in file order, and derives the body inertias
    /// again: `m <- f m`, `I_C <- f I_C`, centre of mass unchanged. One positive factor on
    /// both keeps a physical link physical (the tensor stays positive definite and keeps its
    /// triangle inequality). A factor that breaks a check (negative, not finite, zero on the
    /// only mass of a moving body) is an error and leaves the model unchanged.
    pub fn scale_link_inertias(
        &mut self,
        mut factor: impl FnMut(&LinkInertial) -> f64,
    ) -> Result<()> {
        let mut links = self.links.clone();
        for l in &mut links {
            let f = factor(l);
            if !f.is_finite() {
                return Err(crate::Error::InvalidValue {
                    element: l.link.clone(),
                    reason: format!("inertia scale factor {f} is not finite"),
                });
            }
            l.mass *= f;
            for v in &mut l.inertia {
                *v *= f;
            }
        }
        self.replace_links(links)
    }

    fn replace_links(&mut self, links: Vec<LinkInertial>) -> Result<()> {
        let inertias = body_inertias(&links, &self.attachments, &self.joints, &self.turns)?;
        self.links = links;
        self.inertias = inertias;
        Ok(())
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

/// Relative tolerance of the triangle-inequality check on principal moments, loose enough for
/// URDFs that print inertias to a few digits.
const TRIANGLE_RTOL: f64 = 1e-9;

/// `Ok` when every component of `v` is finite, else an error naming `element` and `what`.
pub(crate) fn finite3(element: &str, what: &str, v: &[f64; 3]) -> Result<()> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(Error::InvalidValue {
            element: element.to_string(),
            reason: format!("{what} {v:?} is not finite"),
        })
    }
}

/// The link's spatial inertia in its own frame, after checking mass and tensor.
pub(crate) fn link_inertia(inertial: &LinkInertial) -> Result<Inertia> {
    let name = &inertial.link;
    let m = inertial.mass;
    if !m.is_finite() {
        return Err(Error::InvalidValue {
            element: name.clone(),
            reason: format!("mass {m} is not finite"),
        });
    }
    if m < 0.0 {
        return Err(Error::NegativeMass {
            link: name.clone(),
            mass: m,
        });
    }
    let [ixx, ixy, ixz, iyy, iyz, izz] = inertial.inertia;
    let i = Mat3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz);
    if i.iter().any(|x| !x.is_finite()) {
        return Err(Error::InvalidValue {
            element: name.clone(),
            reason: "inertia tensor is not finite".to_string(),
        });
    }
    if m == 0.0 && i == Mat3::zeros() {
        // A massless link (a frame marker); nothing to check.
        return Ok(Inertia::zero());
    }
    let mut moments: [f64; 3] = nalgebra::SymmetricEigen::new(i).eigenvalues.into();
    moments.sort_by(f64::total_cmp);
    if moments[0] <= 0.0 {
        return Err(Error::InertiaNotPositiveDefinite {
            link: name.clone(),
            moments,
        });
    }
    if moments[0] + moments[1] < moments[2] * (1.0 - TRIANGLE_RTOL) {
        return Err(Error::InertiaTriangleInequality {
            link: name.clone(),
            moments,
        });
    }
    finite3(name, "origin xyz", &inertial.origin_xyz)?;
    finite3(name, "origin rpy", &inertial.origin_rpy)?;
    let frame = Se3::from_xyz_rpy(inertial.origin_xyz, inertial.origin_rpy);
    let i_c = frame.rotation * i * frame.rotation.transpose();
    Ok(Inertia::from_com(m, frame.translation, i_c))
}

/// Body inertias in the (axis-aligned) body frames: each link's inertia placed in its body,
/// summed in traversal order, then turned with its body. Loading and
/// [`Model::set_link_inertial`] / [`Model::scale_link_inertias`] both derive them here.
///
/// A body whose whole subtree is massless has `D = S^T I^A S = 0`: its acceleration is
/// undefined, so it is refused ([`Error::MasslessLink`]) rather than left to give NaN in ABA.
pub(crate) fn body_inertias(
    links: &[LinkInertial],
    attachments: &[Attachment],
    joints: &[Joint],
    turns: &[Mat3],
) -> Result<Vec<Inertia>> {
    let mut inertias = vec![Inertia::zero(); joints.len() + 1];
    for a in attachments {
        let y = link_inertia(&links[a.link])?;
        inertias[a.body] = inertias[a.body].add(&a.placement.act_inertia(&y));
    }
    let mut subtree_mass: Vec<f64> = inertias.iter().map(|y| y.mass).collect();
    for k in (0..joints.len()).rev() {
        let p = joints[k].parent;
        subtree_mass[p] += subtree_mass[k + 1];
    }
    for (k, j) in joints.iter().enumerate() {
        if subtree_mass[k + 1] <= 0.0 {
            return Err(Error::MasslessLink {
                link: j.link.clone(),
                joint: j.name.clone(),
            });
        }
    }
    for (y, turn) in inertias.iter_mut().zip(turns) {
        *y = Se3::new(turn.transpose(), Vec3::zeros()).act_inertia(y);
    }
    Ok(inertias)
}
