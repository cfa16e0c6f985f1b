//! URDF inputs that used to crash or mislead: XML nested deep enough to overflow the stack,
//! `<mimic>` joints that were silently treated as independent, and chains long enough that
//! the mass matrix cannot be allocated.
use delan_sim::urdf::{MAX_JOINTS, MAX_XML_DEPTH};
use delan_sim::{model_from_str, Error, UrdfOptions};

const LINK: &str = r#"<inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;

/// A two-joint arm whose link `a` holds `extra` levels of nested unknown elements (robot and
/// link are two more levels).
fn arm(extra: usize, mimic: &str) -> String {
    format!(
        r#"<robot name="r">
  <link name="base"/>
  <link name="a">{LINK}{open}{close}</link>
  <link name="b">{LINK}</link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>{mimic}</joint>
</robot>"#,
        open = "<x>".repeat(extra),
        close = "</x>".repeat(extra),
    )
}

#[test]
fn nesting_up_to_the_limit_loads() {
    let m = model_from_str(&arm(MAX_XML_DEPTH - 2, ""), &UrdfOptions::new()).unwrap();
    assert_eq!(m.nv(), 2);
}

#[test]
fn nesting_beyond_the_limit_is_an_error_naming_both_depths() {
    for (extra, found) in [(MAX_XML_DEPTH - 1, MAX_XML_DEPTH + 1), (30_000, 30_002)] {
        let e = model_from_str(&arm(extra, ""), &UrdfOptions::new()).unwrap_err();
        assert!(
            matches!(e, Error::XmlTooDeep { limit, found: f } if limit == MAX_XML_DEPTH && f == found),
            "{e:?}"
        );
        assert!(e.to_string().contains(&format!("{found} deep")), "{e}");
    }
    // Unclosed: the depth reached is still reported, no overflow on the way.
    let e = model_from_str(
        &format!("<robot>{}", "<x>".repeat(50_000)),
        &UrdfOptions::new(),
    )
    .unwrap_err();
    assert!(
        matches!(e, Error::XmlTooDeep { found: 50_001, .. }),
        "{e:?}"
    );
}

#[test]
fn a_mimic_joint_is_refused_by_name_unless_locked() {
    let text = arm(0, r#"<mimic joint="j1" multiplier="2" offset="0.1"/>"#);
    let e = model_from_str(&text, &UrdfOptions::new()).unwrap_err();
    assert!(
        matches!(&e, Error::MimicJoint { joint, mimicked } if joint == "j2" && mimicked == "j1"),
        "{e:?}"
    );
    assert!(e.to_string().contains("`j2` mimics joint `j1`"), "{e}");
    // Locked, the coupling is gone and the rest loads.
    let m = model_from_str(&text, &UrdfOptions::new().lock("j2")).unwrap();
    assert_eq!(m.nv(), 1);
}

#[test]
fn malformed_xml_names_the_position() {
    let e = model_from_str(
        "<robot name='r'><link name='a'></robot>",
        &UrdfOptions::new(),
    )
    .unwrap_err();
    assert!(matches!(e, Error::Xml(_)), "{e:?}");
    assert!(e.to_string().contains("at byte"), "{e}");
}

/// A serial chain of `n` joints (`fixed` of them fixed, the rest revolute), one link each.
fn chain(n: usize, fixed: usize) -> String {
    let mut s = String::from("<robot name=\"chain\">\n<link name=\"l0\"/>\n");
    for k in 1..=n {
        let kind = if k <= fixed { "fixed" } else { "revolute" };
        s.push_str(&format!(
            "<link name=\"l{k}\">{LINK}</link>\n\
             <joint name=\"j{k}\" type=\"{kind}\"><parent link=\"l{}\"/><child link=\"l{k}\"/>\
             <origin xyz=\"0 0 0.1\"/><axis xyz=\"0 1 0\"/>\
             <limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint>\n",
            k - 1
        ));
    }
    s.push_str("</robot>");
    s
}

/// Before the bound, a 20,000-link chain loaded and `delan dynamics` then aborted
/// allocating its 3.2 GB mass matrix.
#[test]
fn a_urdf_with_more_joints_than_the_bound_is_refused_naming_both_counts() {
    let m = model_from_str(&chain(MAX_JOINTS, 0), &UrdfOptions::new()).unwrap();
    assert_eq!(m.nv(), MAX_JOINTS);
    // Fixed joints count too: each is walked like a moving one.
    for (n, fixed) in [
        (MAX_JOINTS + 1, 0),
        (20_000, 0),
        (MAX_JOINTS + 1, MAX_JOINTS),
    ] {
        let t = std::time::Instant::now();
        let e = model_from_str(&chain(n, fixed), &UrdfOptions::new()).unwrap_err();
        assert!(
            matches!(e, Error::TooManyJoints { found, limit } if found == n && limit == MAX_JOINTS),
            "{e:?}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("{n} joints")) && msg.contains(&format!("limit of {MAX_JOINTS}")),
            "{msg}"
        );
        assert!(t.elapsed().as_secs_f64() < 5.0, "{n}: {:?}", t.elapsed());
    }
}
