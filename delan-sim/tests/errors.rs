//! Bad URDFs and bad simulator input give typed errors, never a panic or a NaN state.
mod common;

use delan_sim::{
    model_from_file, model_from_str, robots, Error, Integrator, SensorNoise, Simulator,
    SimulatorConfig, UrdfOptions,
};

/// A one-joint arm whose link inertial block and joint type can be replaced.
fn one_joint(joint_type: &str, inertial: &str) -> String {
    format!(
        r#"<robot name="t">
  <link name="base"/>
  <link name="arm">{inertial}</link>
  <joint name="j1" type="{joint_type}">
    <parent link="base"/><child link="arm"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>"#
    )
}

fn inertial(mass: f64, ixx: f64, iyy: f64, izz: f64, ixy: f64) -> String {
    format!(
        r#"<inertial><origin xyz="0.1 0 0"/><mass value="{mass}"/>
        <inertia ixx="{ixx}" ixy="{ixy}" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial>"#
    )
}

fn load(text: &str) -> Result<delan_sim::Model, Error> {
    model_from_str(text, &UrdfOptions::new())
}

#[test]
fn good_one_joint_arm_loads() {
    let m = load(&one_joint("revolute", &inertial(1.0, 0.1, 0.1, 0.1, 0.0))).unwrap();
    assert_eq!(m.nv(), 1);
    assert_eq!(m.joint_names(), ["j1"]);
}

#[test]
fn missing_file() {
    let err = model_from_file("/nonexistent/robot.urdf", &UrdfOptions::new()).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err:?}");
}

#[test]
fn xml_error() {
    let err = load("<robot name=\"t\"><link name=\"a\"></robot>").unwrap_err();
    assert!(matches!(err, Error::Xml(_)), "{err:?}");
    let err = load("not xml at all").unwrap_err();
    assert!(matches!(err, Error::Xml(_)), "{err:?}");
}

#[test]
fn moving_link_without_mass() {
    let err = load(&one_joint("revolute", "")).unwrap_err();
    assert!(
        matches!(&err, Error::MasslessLink { link, joint } if link == "arm" && joint == "j1"),
        "{err:?}"
    );
    // A massless link is fine when it carries mass further out (a joint-to-joint spacer).
    let spacer = r#"<robot name="t">
  <link name="base"/><link name="spacer"/>
  <link name="arm"><inertial><origin xyz="0.1 0 0"/><mass value="1"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="spacer"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="spacer"/><child link="arm"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>"#;
    assert_eq!(load(spacer).unwrap().nv(), 2);
}

#[test]
fn negative_mass() {
    let err = load(&one_joint("revolute", &inertial(-1.0, 0.1, 0.1, 0.1, 0.0))).unwrap_err();
    assert!(
        matches!(err, Error::NegativeMass { mass, .. } if mass == -1.0),
        "{err:?}"
    );
}

#[test]
fn inertia_not_positive_definite() {
    // Zero moment about z.
    let err = load(&one_joint("revolute", &inertial(1.0, 0.1, 0.1, 0.0, 0.0))).unwrap_err();
    assert!(
        matches!(err, Error::InertiaNotPositiveDefinite { .. }),
        "{err:?}"
    );
    // Positive diagonal, but the product of inertia makes it indefinite.
    let err = load(&one_joint("revolute", &inertial(1.0, 0.1, 0.1, 0.1, 0.2))).unwrap_err();
    assert!(
        matches!(err, Error::InertiaNotPositiveDefinite { .. }),
        "{err:?}"
    );
}

#[test]
fn inertia_breaks_triangle_inequality() {
    let err = load(&one_joint("revolute", &inertial(1.0, 0.1, 0.1, 0.3, 0.0))).unwrap_err();
    assert!(
        matches!(err, Error::InertiaTriangleInequality { .. }),
        "{err:?}"
    );
    // On the boundary (a thin disc: ixx + iyy = izz) is physical.
    load(&one_joint("revolute", &inertial(1.0, 0.1, 0.1, 0.2, 0.0))).unwrap();
}

#[test]
fn unknown_joint_type() {
    let err = load(&one_joint("hinge", &inertial(1.0, 0.1, 0.1, 0.1, 0.0))).unwrap_err();
    assert!(
        matches!(&err, Error::UnknownJointType { joint, kind } if joint == "j1" && kind == "hinge"),
        "{err:?}"
    );
    let err = load(&one_joint("floating", &inertial(1.0, 0.1, 0.1, 0.1, 0.0))).unwrap_err();
    assert!(matches!(err, Error::UnsupportedJointType { .. }), "{err:?}");
}

const LINK: &str = r#"<inertial><mass value="1"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;

fn joint(name: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    )
}

#[test]
fn joint_cycle() {
    let text = format!(
        r#"<robot name="t"><link name="base"/><link name="a">{LINK}</link><link name="b">{LINK}</link>
        {}{}{}</robot>"#,
        joint("j1", "base", "a"),
        joint("j2", "a", "b"),
        joint("j3", "b", "a"),
    );
    let err = load(&text).unwrap_err();
    assert!(matches!(err, Error::JointCycle { .. }), "{err:?}");
    // A closed loop with no link outside it: no link without a parent.
    let text = format!(
        r#"<robot name="t"><link name="a">{LINK}</link><link name="b">{LINK}</link>
        {}{}</robot>"#,
        joint("j1", "a", "b"),
        joint("j2", "b", "a"),
    );
    let err = load(&text).unwrap_err();
    assert!(matches!(err, Error::JointCycle { .. }), "{err:?}");
}

#[test]
fn missing_parent_or_child() {
    let text = format!(
        r#"<robot name="t"><link name="base"/><link name="a">{LINK}</link>{}</robot>"#,
        joint("j1", "nowhere", "a"),
    );
    let err = load(&text).unwrap_err();
    assert!(
        matches!(&err, Error::MissingParent { joint, link } if joint == "j1" && link == "nowhere"),
        "{err:?}"
    );
    let text = format!(
        r#"<robot name="t"><link name="base"/>{}</robot>"#,
        joint("j1", "base", "ghost"),
    );
    let err = load(&text).unwrap_err();
    assert!(matches!(err, Error::MissingChild { .. }), "{err:?}");
}

#[test]
fn several_roots_need_a_base_link() {
    let text = format!(
        r#"<robot name="t"><link name="base"/><link name="stray"/><link name="a">{LINK}</link>{}</robot>"#,
        joint("j1", "base", "a"),
    );
    let err = load(&text).unwrap_err();
    assert!(matches!(err, Error::NoBaseLink(_)), "{err:?}");
    let m = model_from_str(&text, &UrdfOptions::new().base_link("base")).unwrap();
    assert_eq!(m.nv(), 1);
    let err = model_from_str(&text, &UrdfOptions::new().base_link("nope")).unwrap_err();
    assert!(matches!(err, Error::UnknownBaseLink(_)), "{err:?}");
}

#[test]
fn unknown_locked_joint() {
    let err = model_from_str(robots::WAM7_URDF, &UrdfOptions::new().lock("wam_j9")).unwrap_err();
    assert!(
        matches!(&err, Error::UnknownLockedJoint(n) if n == "wam_j9"),
        "{err:?}"
    );
}

fn two_link_sim(integrator: Integrator) -> Simulator {
    Simulator::new(
        common::bundled("two-link").unwrap(),
        SimulatorConfig::new(1e-3).integrator(integrator),
    )
    .unwrap()
}

#[test]
fn non_finite_simulator_input_is_an_error() {
    for integrator in [Integrator::Rk4, Integrator::SemiImplicitEuler] {
        let mut sim = two_link_sim(integrator);
        sim.set_state(&[0.1, 0.2], &[0.0, 0.3]).unwrap();
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let err = sim.set_state(&[bad, 0.0], &[0.0, 0.0]).unwrap_err();
            assert!(matches!(err, Error::NonFinite { what: "q" }), "{err:?}");
            let err = sim.set_state(&[0.0, 0.0], &[0.0, bad]).unwrap_err();
            assert!(matches!(err, Error::NonFinite { what: "qd" }), "{err:?}");
            let err = sim.step(&[bad, 0.0]).unwrap_err();
            assert!(matches!(err, Error::NonFinite { what: "tau" }), "{err:?}");
        }
        // The state is untouched by the refused calls.
        assert_eq!(sim.q(), &[0.1, 0.2]);
        assert_eq!(sim.qd(), &[0.0, 0.3]);
        assert_eq!(sim.time(), 0.0);
        // A finite torque so large that the step overflows is refused too.
        let err = sim.step(&[1e308, -1e308]).unwrap_err();
        assert!(matches!(err, Error::NonFinite { .. }), "{err:?}");
        assert_eq!(sim.q(), &[0.1, 0.2]);
        let err = sim.step(&[1.0]).unwrap_err();
        assert!(matches!(err, Error::DimensionMismatch { .. }), "{err:?}");
        sim.step(&[0.0, 0.0]).unwrap();
        assert!(sim.q().iter().all(|x| x.is_finite()));
    }
}

#[test]
fn bad_simulator_settings() {
    let model = common::bundled("two-link").unwrap();
    for dt in [0.0, -1e-3, f64::NAN] {
        let err = Simulator::new(model.clone(), SimulatorConfig::new(dt))
            .err()
            .unwrap();
        assert!(matches!(err, Error::InvalidSetting(_)), "{err:?}");
    }
    let noise = SensorNoise {
        q_std: -1.0,
        qd_std: 0.0,
        qdd_std: 0.0,
        seed: 1,
    };
    let err = Simulator::new(model, SimulatorConfig::new(1e-3).noise(noise))
        .err()
        .unwrap();
    assert!(matches!(err, Error::InvalidSetting(_)), "{err:?}");
}

#[test]
fn shipped_urdfs_never_panic_when_mangled() {
    // Truncations of real URDFs: every prefix must give Ok or a typed error, never a panic.
    for text in [robots::PANDA_URDF, common::BRANCHED_URDF] {
        for cut in (0..text.len()).step_by(97) {
            let _ = load(&text[..cut]);
        }
    }
}

/// An arm whose joint j1 has this axis and these limits.
fn one_joint_with(axis: &str, lower: &str, upper: &str) -> String {
    one_joint("revolute", &inertial(1.0, 0.1, 0.1, 0.1, 0.0))
        .replace(r#"xyz="0 0 1""#, &format!(r#"xyz="{axis}""#))
        .replace(
            r#"lower="-1" upper="1""#,
            &format!(r#"lower="{lower}" upper="{upper}""#),
        )
}

/// Defect 15 of issue 32: an axis whose norm overflows (or underflows) keeps its
/// direction instead of turning into -z; a zero axis is refused.
#[test]
fn a_huge_or_tiny_joint_axis_keeps_its_direction() {
    let s = std::f64::consts::FRAC_1_SQRT_2;
    for axis in ["1e308 1e308 0", "1e-310 1e-310 0", "3 3 0"] {
        let m = load(&one_joint_with(axis, "-1", "1")).unwrap();
        let a = m.joints()[0].axis;
        assert!(
            (a[0] - s).abs() < 1e-15 && (a[1] - s).abs() < 1e-15 && a[2] == 0.0,
            "{axis}: {a:?}"
        );
    }
    let e = load(&one_joint_with("0 0 0", "-1", "1"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("j1") && e.contains("axis is zero"), "{e}");
}

/// Defect 18 of issue 32: inverted and NaN limits of a revolute joint are refused, naming
/// the joint and both limits; equal limits (a joint held in one place) load.
#[test]
fn inverted_or_nan_joint_limits_are_refused() {
    for (lower, upper) in [("1", "-1"), ("NaN", "1"), ("-1", "NaN")] {
        let e = load(&one_joint_with("0 0 1", lower, upper))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("j1") && e.contains("need lower <= upper"),
            "{lower}..{upper}: {e}"
        );
    }
    let m = load(&one_joint_with("0 0 1", "0.5", "0.5")).unwrap();
    assert_eq!((m.lower_limits()[0], m.upper_limits()[0]), (0.5, 0.5));
}
