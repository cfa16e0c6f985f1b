//! URDF to [`Model`].
//!
//! urdf-rs parses the XML; this module checks what urdf-rs does not (tree structure, masses,
//! inertia tensors, names), merges links attached by fixed (or locked) joints into their parent
//! body, and numbers the moving joints depth-first in file order.
use std::collections::{HashMap, HashSet};
use std::path::Path;

use nalgebra::{Rotation3, Unit};

use crate::error::{Error, Result};
use crate::model::{
    body_inertias, finite3, link_inertia, Attachment, Frame, Joint, JointKind, LinkInertial, Model,
};
use crate::spatial::{Mat3, Se3, Vec3};

/// Standard gravity along `-z`, the default of every model.
pub const DEFAULT_GRAVITY: [f64; 3] = [0.0, 0.0, -9.81];

/// A joint to be turned into a fixed joint at a given position.
#[derive(Clone, Debug, PartialEq)]
struct Lock {
    name: String,
    position: f64,
    required: bool,
}

/// How to turn a URDF into a [`Model`]: base link, locked joints, gravity.
#[derive(Clone, Debug, PartialEq)]
pub struct UrdfOptions {
    base_link: Option<String>,
    locks: Vec<Lock>,
    gravity: Vec3,
}

impl Default for UrdfOptions {
    fn default() -> Self {
        Self {
            base_link: None,
            locks: Vec::new(),
            gravity: Vec3::from(DEFAULT_GRAVITY),
        }
    }
}

impl UrdfOptions {
    /// Defaults: the unique parentless link as base, nothing locked, gravity `(0, 0, -9.81)`.
    pub fn new() -> Self {
        Self::default()
    }

    /// Use `link` as the fixed base; only the subtree below it is modelled.
    pub fn base_link(mut self, link: impl Into<String>) -> Self {
        self.base_link = Some(link.into());
        self
    }

    /// Lock joint `name` at position 0 (it becomes a fixed joint). A joint that is already
    /// fixed stays as it is; a name that does not exist is an error.
    pub fn lock(self, name: impl Into<String>) -> Self {
        self.lock_at(name, 0.0)
    }

    /// Lock joint `name` at `position` (rad or m).
    pub fn lock_at(mut self, name: impl Into<String>, position: f64) -> Self {
        self.locks.push(Lock {
            name: name.into(),
            position,
            required: true,
        });
        self
    }

    /// Lock joint `name` at 0 if the URDF has it; silently nothing otherwise.
    pub fn lock_if_present(mut self, name: impl Into<String>) -> Self {
        self.locks.push(Lock {
            name: name.into(),
            position: 0.0,
            required: false,
        });
        self
    }

    /// Gravity acceleration in the base frame.
    pub fn gravity(mut self, gravity: Vec3) -> Self {
        self.gravity = gravity;
        self
    }
}

/// Reads a URDF file into a [`Model`].
pub fn model_from_file(path: impl AsRef<Path>, options: &UrdfOptions) -> Result<Model> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    model_from_str(&text, options)
}

/// Deepest element nesting accepted. URDFs nest about six deep (robot, link, visual,
/// geometry, mesh); urdf-rs's XML readers recurse once per level, and 30,000 levels overflow
/// the stack.
pub const MAX_XML_DEPTH: usize = 100;

/// The most `<joint>` elements a URDF may have, fixed ones included: 1,000.
///
/// Generous: a humanoid with two hands has about 60 moving joints, a two-arm mobile robot
/// with its sensor frames about 100 joints in all. The bound is there because the cost of a
/// model grows with its joints faster than the file does: the mass matrix is nv x nv (8 MB
/// at 1,000 joints; a 20,000-link chain of a few MB of XML made `delan dynamics` abort
/// allocating 3.2 GB) and the loader's cycle check walks each link's parent chain. Fixed
/// joints count because the loader walks them like the moving ones.
pub const MAX_JOINTS: usize = 1000;

/// Checks `text` with a non-recursive, linear-time XML reader (quick-xml) before urdf-rs
/// sees it: nesting deeper than [`MAX_XML_DEPTH`] is [`Error::XmlTooDeep`] with the depth
/// found, more than [`MAX_JOINTS`] `<joint>` elements is [`Error::TooManyJoints`] with the
/// count (refused here, before urdf-rs builds its tree: 300 MB for a 20,000-joint file),
/// malformed XML is [`Error::Xml`] with the byte offset. Returns the names of the
/// links that have an `<inertial>` element (urdf-rs gives the others a zero default, so the
/// parsed robot no longer tells them apart).
fn check_xml(text: &str) -> Result<HashSet<String>> {
    use quick_xml::events::{BytesStart, Event};
    let mut reader = quick_xml::Reader::from_str(text);
    let (mut depth, mut deepest) = (0usize, 0usize);
    // `<joint>` elements directly inside `<robot>`, the ones urdf-rs reads.
    let mut joints = 0usize;
    let mut declared = HashSet::new();
    // The `<link>` element being read (its name) and its depth: an `<inertial>` directly
    // inside it declares its inertia.
    let mut open_link: Option<(String, usize)> = None;
    let link_name = |e: &BytesStart<'_>| {
        e.try_get_attribute("name")
            .ok()
            .flatten()
            .map(|a| String::from_utf8_lossy(&a.value).into_owned())
    };
    loop {
        match reader.read_event() {
            Ok(Event::Start(e)) => {
                depth += 1;
                deepest = deepest.max(depth);
                match e.local_name().as_ref() {
                    b"link" if depth == 2 => open_link = link_name(&e).map(|n| (n, depth)),
                    b"joint" if depth == 2 => joints += 1,
                    b"inertial" => {
                        if let Some((name, d)) = &open_link {
                            if *d + 1 == depth {
                                declared.insert(name.clone());
                            }
                        }
                    }
                    _ => {}
                }
            }
            Ok(Event::Empty(e)) => {
                deepest = deepest.max(depth + 1);
                if depth == 1 && e.local_name().as_ref() == b"joint" {
                    joints += 1;
                }
                if e.local_name().as_ref() == b"inertial" {
                    if let Some((name, d)) = &open_link {
                        if *d == depth {
                            declared.insert(name.clone());
                        }
                    }
                }
            }
            Ok(Event::End(_)) => {
                if open_link.as_ref().is_some_and(|(_, d)| *d == depth) {
                    open_link = None;
                }
                depth = depth.saturating_sub(1);
            }
            Ok(Event::Eof) => break,
            Ok(_) => {}
            // Too deep already says enough (an unclosed document ends in an error).
            Err(_) if deepest > MAX_XML_DEPTH => break,
            Err(e) => {
                return Err(Error::Xml(format!(
                    "at byte {}: {e}",
                    reader.error_position()
                )))
            }
        }
    }
    if deepest > MAX_XML_DEPTH {
        return Err(Error::XmlTooDeep {
            limit: MAX_XML_DEPTH,
            found: deepest,
        });
    }
    // Before anything sized by the joints: urdf-rs's tree, the loader's cycle check (which
    // walks each link's parent chain, quadratic in a chain's length) and the nv x nv
    // matrices of the model.
    if joints > MAX_JOINTS {
        return Err(Error::TooManyJoints {
            limit: MAX_JOINTS,
            found: joints,
        });
    }
    Ok(declared)
}

/// Parses URDF text into a [`Model`].
pub fn model_from_str(urdf: &str, options: &UrdfOptions) -> Result<Model> {
    let declared = check_xml(urdf)?;
    // urdf-rs reads <joint type> through a closed serde enum, so an unknown type surfaces as a
    // generic XML error; look for one to give it its own error.
    let robot = urdf_rs::read_from_string(urdf)
        .map_err(|e| scan_joint_types(urdf).unwrap_or_else(|| Error::Xml(e.to_string())))?;
    build(&robot, &declared, options)
}

/// The first `<joint ... type="...">` whose type is not a URDF joint type, if any.
fn scan_joint_types(text: &str) -> Option<Error> {
    const KNOWN: [&str; 7] = [
        "revolute",
        "continuous",
        "prismatic",
        "fixed",
        "floating",
        "planar",
        "spherical",
    ];
    let mut rest = text;
    while let Some(pos) = rest.find("<joint") {
        rest = &rest[pos + 6..];
        if !rest.starts_with(|c: char| c.is_whitespace()) {
            continue;
        }
        let tag = &rest[..rest.find('>').unwrap_or(rest.len())];
        if let Some(kind) = attribute(tag, "type") {
            if !KNOWN.contains(&kind) {
                return Some(Error::UnknownJointType {
                    joint: attribute(tag, "name").unwrap_or("?").to_string(),
                    kind: kind.to_string(),
                });
            }
        }
    }
    None
}

/// The value of `name="..."` (or `'...'`) in the text of an opening tag.
fn attribute<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let mut rest = tag;
    while let Some(pos) = rest.find(name) {
        let before = rest[..pos].chars().last();
        rest = &rest[pos + name.len()..];
        if before.is_some_and(|c| !c.is_whitespace()) {
            continue;
        }
        let after = rest.trim_start();
        let Some(after) = after.strip_prefix('=') else {
            continue;
        };
        let after = after.trim_start();
        let quote = after.chars().next()?;
        if quote != '"' && quote != '\'' {
            return None;
        }
        let body = &after[1..];
        return body.find(quote).map(|end| &body[..end]);
    }
    None
}

/// The unit vector along a finite joint axis a: (a / m) / |a / m| with m = max_i |a_i|,
/// so that |a| neither overflows (1e308 components, whose norm is infinite and whose
/// quotient by it is zero) nor underflows (subnormal components); a zero axis is an error.
fn unit_axis(joint: &str, a: Vec3) -> Result<Vec3> {
    let m = a.amax();
    if m == 0.0 {
        return Err(Error::InvalidValue {
            element: joint.to_string(),
            reason: "joint axis is zero".to_string(),
        });
    }
    let scaled = a / m;
    Ok(scaled / scaled.norm())
}

fn pose(element: &str, p: &urdf_rs::Pose) -> Result<Se3> {
    finite3(element, "origin xyz", &p.xyz.0)?;
    finite3(element, "origin rpy", &p.rpy.0)?;
    Ok(Se3::from_xyz_rpy(p.xyz.0, p.rpy.0))
}

/// A URDF link's inertial parameters as the file gives them.
fn link_inertial(link: &urdf_rs::Link, declared: &HashSet<String>) -> LinkInertial {
    let i = &link.inertial;
    let t = &i.inertia;
    LinkInertial {
        link: link.name.clone(),
        declared: declared.contains(&link.name),
        mass: i.mass.value,
        inertia: [t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz],
        origin_xyz: i.origin.xyz.0,
        origin_rpy: i.origin.rpy.0,
    }
}

/// A pending visit of the depth-first traversal.
struct Visit {
    link: usize,
    /// The URDF joint that leads here (None for the base link).
    via: Option<usize>,
    /// Body the parent link belongs to.
    parent_body: usize,
    /// Placement of the parent link's frame in `parent_body`'s frame.
    parent_placement: Se3,
}

fn build(
    robot: &urdf_rs::Robot,
    declared: &HashSet<String>,
    options: &UrdfOptions,
) -> Result<Model> {
    let links: Vec<LinkInertial> = robot
        .links
        .iter()
        .map(|l| link_inertial(l, declared))
        .collect();
    let mut link_index: HashMap<&str, usize> = HashMap::new();
    for (i, l) in robot.links.iter().enumerate() {
        if link_index.insert(l.name.as_str(), i).is_some() {
            return Err(Error::Xml(format!("link `{}` is defined twice", l.name)));
        }
    }
    let mut joint_names: HashMap<&str, usize> = HashMap::new();
    let nl = robot.links.len();
    let mut parent_joint: Vec<Option<usize>> = vec![None; nl];
    let mut parent_link: Vec<Option<usize>> = vec![None; nl];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); nl];
    for (ji, j) in robot.joints.iter().enumerate() {
        if joint_names.insert(j.name.as_str(), ji).is_some() {
            return Err(Error::Xml(format!("joint `{}` is defined twice", j.name)));
        }
        let p = *link_index
            .get(j.parent.link.as_str())
            .ok_or_else(|| Error::MissingParent {
                joint: j.name.clone(),
                link: j.parent.link.clone(),
            })?;
        let c = *link_index
            .get(j.child.link.as_str())
            .ok_or_else(|| Error::MissingChild {
                joint: j.name.clone(),
                link: j.child.link.clone(),
            })?;
        if parent_joint[c].is_some() || p == c {
            return Err(Error::JointCycle {
                link: j.child.link.clone(),
            });
        }
        parent_joint[c] = Some(ji);
        parent_link[c] = Some(p);
        children[p].push(ji);
    }
    // Every link has at most one parent now; a cycle is a parent chain that never ends.
    for start in 0..nl {
        let mut l = start;
        let mut steps = 0;
        while let Some(p) = parent_link[l] {
            l = p;
            steps += 1;
            if steps > nl {
                return Err(Error::JointCycle {
                    link: robot.links[start].name.clone(),
                });
            }
        }
    }
    let base = match &options.base_link {
        Some(name) => *link_index
            .get(name.as_str())
            .ok_or_else(|| Error::UnknownBaseLink(name.clone()))?,
        None => {
            let roots: Vec<usize> = (0..nl).filter(|&l| parent_link[l].is_none()).collect();
            match roots.as_slice() {
                [r] => *r,
                [] => return Err(Error::NoBaseLink("the URDF has no links".to_string())),
                many => {
                    let names: Vec<&str> =
                        many.iter().map(|&l| robot.links[l].name.as_str()).collect();
                    return Err(Error::NoBaseLink(format!(
                        "several links have no parent joint ({}); name one as the base link",
                        names.join(", ")
                    )));
                }
            }
        }
    };
    let mut locked: HashMap<usize, f64> = HashMap::new();
    for lock in &options.locks {
        match joint_names.get(lock.name.as_str()) {
            Some(&ji) => {
                if !lock.position.is_finite() {
                    return Err(Error::InvalidValue {
                        element: lock.name.clone(),
                        reason: "lock position is not finite".to_string(),
                    });
                }
                locked.insert(ji, lock.position);
            }
            None if lock.required => return Err(Error::UnknownLockedJoint(lock.name.clone())),
            None => {}
        }
    }
    if !options.gravity.iter().all(|g| g.is_finite()) {
        return Err(Error::InvalidSetting("gravity is not finite".to_string()));
    }

    let mut joints: Vec<Joint> = Vec::new();
    let mut attachments: Vec<Attachment> = Vec::new();
    let mut frames: Vec<Frame> = Vec::new();
    let mut stack = vec![Visit {
        link: base,
        via: None,
        parent_body: 0,
        parent_placement: Se3::identity(),
    }];
    while let Some(visit) = stack.pop() {
        let link = &robot.links[visit.link];
        let (body, placement) = match visit.via {
            None => (0, Se3::identity()),
            Some(ji) => {
                let uj = &robot.joints[ji];
                let origin = visit.parent_placement.compose(&pose(&uj.name, &uj.origin)?);
                let kind = match uj.joint_type {
                    urdf_rs::JointType::Fixed => None,
                    urdf_rs::JointType::Revolute => Some(JointKind::Revolute),
                    urdf_rs::JointType::Continuous => Some(JointKind::Continuous),
                    urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic),
                    ref other => {
                        return Err(Error::UnsupportedJointType {
                            joint: uj.name.clone(),
                            kind: format!("{other:?}").to_lowercase(),
                        })
                    }
                };
                let axis = if kind.is_some() {
                    finite3(&uj.name, "axis", &uj.axis.xyz.0)?;
                    unit_axis(&uj.name, Vec3::from(uj.axis.xyz.0))?
                } else {
                    Vec3::x()
                };
                match (kind, locked.get(&ji)) {
                    (None, _) => (visit.parent_body, origin),
                    (Some(kind), Some(&pos)) => {
                        make_joint(uj, kind, axis, visit.parent_body, origin)?;
                        (
                            visit.parent_body,
                            origin.compose(&axis_motion(kind, &axis, pos)),
                        )
                    }
                    (Some(_), None) if uj.mimic.is_some() => {
                        return Err(Error::MimicJoint {
                            joint: uj.name.clone(),
                            mimicked: uj.mimic.as_ref().map_or(String::new(), |m| m.joint.clone()),
                        })
                    }
                    (Some(kind), None) => {
                        let j = make_joint(uj, kind, axis, visit.parent_body, origin)?;
                        joints.push(j);
                        (joints.len(), Se3::identity())
                    }
                }
            }
        };
        // Checked here so a bad link is reported where the traversal meets it; summed into
        // the bodies afterwards by `body_inertias`, the code that also re-derives them.
        link_inertia(&links[visit.link])?;
        attachments.push(Attachment {
            link: visit.link,
            body,
            placement,
        });
        frames.push(Frame {
            name: link.name.clone(),
            body,
            placement,
        });
        for &ji in children[visit.link].iter().rev() {
            stack.push(Visit {
                link: link_index[robot.joints[ji].child.link.as_str()],
                via: Some(ji),
                parent_body: body,
                parent_placement: placement,
            });
        }
    }
    let turns = align_axes_with_z(&mut joints, &mut frames);
    let inertias = body_inertias(&links, &attachments, &joints, &turns)?;
    Ok(Model {
        name: robot.name.clone(),
        base_link: robot.links[base].name.clone(),
        joints,
        inertias,
        frames,
        gravity: options.gravity,
        links,
        attachments,
        turns,
    })
}

/// The joint displacement by `q` about / along a unit axis: `(Rot(a, q), 0)` or `(I, a q)`.
fn axis_motion(kind: JointKind, axis: &Vec3, q: f64) -> Se3 {
    match kind {
        JointKind::Prismatic => Se3::new(Mat3::identity(), axis * q),
        _ => Se3::new(
            *Rotation3::from_axis_angle(&Unit::new_unchecked(*axis), q).matrix(),
            Vec3::zeros(),
        ),
    }
}

/// A rotation taking `+z` to the unit vector `a` (the identity when `a` is `+z`).
fn z_to(a: &Vec3) -> Mat3 {
    if *a == Vec3::z() {
        Mat3::identity()
    } else if *a == -Vec3::z() {
        Mat3::from_diagonal(&Vec3::new(1.0, -1.0, -1.0))
    } else {
        match Rotation3::rotation_between(&Vec3::z(), a) {
            Some(r) => *r.matrix(),
            None => Mat3::from_diagonal(&Vec3::new(1.0, -1.0, -1.0)),
        }
    }
}

/// Turns every body frame about its origin so its joint axis becomes `+z`: joint placements
/// become `R_parent^T placement R_a` and frame placements on the body `R_a^T placement`;
/// returns the turns `R_a` per body, which [`body_inertias`] applies to the inertias
/// (`R_a^T Y R_a`). Nothing physical changes; the algorithms then only ever rotate about (or
/// slide along) `z`.
fn align_axes_with_z(joints: &mut [Joint], frames: &mut [Frame]) -> Vec<Mat3> {
    let mut turn = vec![Mat3::identity(); joints.len() + 1];
    for (k, j) in joints.iter().enumerate() {
        turn[k + 1] = z_to(&j.axis);
    }
    for (k, j) in joints.iter_mut().enumerate() {
        let back = Se3::new(turn[j.parent].transpose(), Vec3::zeros());
        let to = Se3::new(turn[k + 1], Vec3::zeros());
        j.placement = back.compose(&j.placement).compose(&to);
    }
    for f in frames.iter_mut() {
        f.placement = Se3::new(turn[f.body].transpose(), Vec3::zeros()).compose(&f.placement);
    }
    turn
}

fn make_joint(
    uj: &urdf_rs::Joint,
    kind: JointKind,
    axis: Vec3,
    parent: usize,
    placement: Se3,
) -> Result<Joint> {
    let (lower, upper) = match kind {
        JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
        _ => (uj.limit.lower, uj.limit.upper),
    };
    // NaN would read as "no limit" downstream (every comparison with it is false), and an
    // inverted range gives the limits-centred cosines a negative amplitude.
    if lower.is_nan() || upper.is_nan() || lower > upper {
        return Err(Error::InvalidValue {
            element: uj.name.clone(),
            reason: format!("joint limits lower {lower} and upper {upper}: need lower <= upper"),
        });
    }
    let (damping, friction) = uj
        .dynamics
        .as_ref()
        .map_or((0.0, 0.0), |d| (d.damping, d.friction));
    for (what, v) in [("damping", damping), ("friction", friction)] {
        if !v.is_finite() || v < 0.0 {
            return Err(Error::InvalidValue {
                element: uj.name.clone(),
                reason: format!("{what} {v} must be finite and non-negative"),
            });
        }
    }
    Ok(Joint {
        name: uj.name.clone(),
        link: uj.child.link.clone(),
        kind,
        axis,
        parent,
        placement,
        lower,
        upper,
        effort: uj.limit.effort,
        velocity: uj.limit.velocity,
        damping,
        friction,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attribute_parsing() {
        let tag = r#" name="j1"  type = 'hinge' other="x""#;
        assert_eq!(attribute(tag, "name"), Some("j1"));
        assert_eq!(attribute(tag, "type"), Some("hinge"));
        assert_eq!(attribute(" mytype=\"a\"", "type"), None);
    }
}
