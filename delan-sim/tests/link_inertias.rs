//! Changing link inertias after loading: the body inertias are derived again exactly as a
//! URDF with those numbers would give them.
mod common;
use delan_sim::{gravity, model_from_str, rnea, Data, Error, LinkInertial, UrdfOptions};

/// `text` with link `link`'s `<mass value>` and `<inertia ..>` numbers multiplied by `f`,
/// written the way Rust prints an f64 (shortest round trip, so parsing gives `v * f` exactly).
fn scaled_urdf(text: &str, link: &str, f: f64) -> String {
    let start = text.find(&format!("<link name=\"{link}\"")).unwrap();
    let end = start + text[start..].find("</link>").unwrap();
    let mut body = text[start..end].to_string();
    for tag in ["<mass ", "<inertia "] {
        let at = body.find(tag).unwrap();
        let close = at + body[at..].find("/>").unwrap();
        let mut out = String::new();
        let mut rest = &body[at..close];
        while let Some(q) = rest.find("=\"") {
            out.push_str(&rest[..q + 2]);
            rest = &rest[q + 2..];
            let e = rest.find('"').unwrap();
            let v: f64 = rest[..e].parse().unwrap();
            out.push_str(&format!("{}", v * f));
            rest = &rest[e..];
        }
        out.push_str(rest);
        body.replace_range(at..close, &out);
    }
    format!("{}{}{}", &text[..start], body, &text[end..])
}

#[test]
fn scaling_one_link_equals_the_scaled_urdf() {
    for (name, link, f) in [
        ("two-link", "link2", 1.7),
        ("wam7", "wam_link3", 0.43),
        ("panda", "panda_link5", 2.2),
    ] {
        let text = match name {
            "two-link" => delan_sim::robots::TWO_LINK_URDF,
            "wam7" => delan_sim::robots::WAM7_URDF,
            _ => delan_sim::robots::PANDA_URDF,
        };
        let mut model = common::bundled(name).unwrap();
        model
            .scale_link_inertias(|l| if l.link == link { f } else { 1.0 })
            .unwrap();
        let want = model_from_str(&scaled_urdf(text, link, f), &UrdfOptions::new()).unwrap();
        assert_eq!(model, want, "{name}");
        assert_ne!(model, common::bundled(name).unwrap(), "{name}");
    }
}

#[test]
fn links_are_listed_in_file_order_with_what_the_file_declares() {
    let model = common::bundled("two-link").unwrap();
    let links: Vec<(&str, bool)> = model
        .link_inertials()
        .iter()
        .map(|l| (l.link.as_str(), l.declared))
        .collect();
    assert_eq!(
        links,
        [
            ("world", false),
            ("base_link", false),
            ("link1", true),
            ("link2", true),
            ("tip", false)
        ]
    );
    assert_eq!(model.link_inertials()[2].mass, 0.07013999943888001);
    // The WAM's base link has no <inertial>; a comment mentioning one does not count.
    let wam = common::bundled("wam7").unwrap();
    let declared = wam.link_inertials().iter().filter(|l| l.declared).count();
    assert_eq!(declared, 7);
}

#[test]
fn doubling_every_link_doubles_gravity_and_inverse_dynamics() {
    let nominal = common::bundled("wam7").unwrap();
    let mut heavy = nominal.clone();
    heavy.scale_link_inertias(|_| 2.0).unwrap();
    assert_eq!(heavy.moving_mass(), 2.0 * nominal.moving_mass());
    let (q, qd, qdd) = ([0.3; 7], [0.5; 7], [-0.2; 7]);
    let (mut d0, mut d1) = (Data::new(&nominal), Data::new(&heavy));
    let g0 = gravity(&nominal, &mut d0, &q).clone();
    let g1 = gravity(&heavy, &mut d1, &q).clone();
    let t0 = rnea(&nominal, &mut d0, &q, &qd, &qdd).clone();
    let t1 = rnea(&heavy, &mut d1, &q, &qd, &qdd).clone();
    for i in 0..7 {
        assert!(
            (g1[i] - 2.0 * g0[i]).abs() <= 1e-12 * (1.0 + g0[i].abs()),
            "{i}"
        );
        assert!(
            (t1[i] - 2.0 * t0[i]).abs() <= 1e-12 * (1.0 + t0[i].abs()),
            "{i}"
        );
    }
}

#[test]
fn setting_a_link_changes_it_and_bad_values_change_nothing() {
    let nominal = common::bundled("two-link").unwrap();
    let mut model = nominal.clone();
    let mut l = model.link_inertials()[3].clone();
    l.mass *= 3.0;
    model.set_link_inertial(l.clone()).unwrap();
    assert_eq!(model.link_inertials()[3], l);
    let added = 2.0 * nominal.link_inertials()[3].mass;
    assert!((model.moving_mass() - nominal.moving_mass() - added).abs() < 1e-15);

    let before = model.clone();
    let mut bad = l.clone();
    bad.mass = -1.0;
    let e = model.set_link_inertial(bad).unwrap_err();
    assert!(
        matches!(e, Error::NegativeMass { ref link, .. } if link == "link2"),
        "{e:?}"
    );
    let mut bad = l.clone();
    bad.inertia = [1.0, 0.0, 0.0, 1.0, 0.0, 3.0];
    let e = model.set_link_inertial(bad).unwrap_err();
    assert!(
        matches!(e, Error::InertiaTriangleInequality { .. }),
        "{e:?}"
    );
    let e = model.scale_link_inertias(|_| f64::NAN).unwrap_err();
    assert!(e.to_string().contains("not finite"), "{e}");
    // Zero on the only mass of a moving body leaves its acceleration undefined.
    let e = model
        .scale_link_inertias(|l| if l.link == "link2" { 0.0 } else { 1.0 })
        .unwrap_err();
    assert!(matches!(e, Error::MasslessLink { .. }), "{e:?}");
    let e = model
        .set_link_inertial(LinkInertial {
            link: "elbow".into(),
            ..l
        })
        .unwrap_err();
    assert!(e.to_string().contains("elbow"), "{e}");
    assert_eq!(model, before);
}
