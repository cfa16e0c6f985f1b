//! Shared test fixtures.
#![allow(dead_code)]
use delan_sim::spatial::Vec3;
use delan_sim::{model_from_str, robots, Model, UrdfOptions};

/// A branched 5-dof tree that exercises what the bundled serial arms do not: two branches off
/// one body, a prismatic joint, a continuous joint, a general (non-coordinate) axis, a fixed
/// joint whose massive child is merged into its parent, and a rotated inertial frame.
pub const BRANCHED_URDF: &str = r#"<?xml version="1.0"?>
<robot name="branched">
  <link name="base"/>
  <link name="torso">
    <inertial>
      <origin xyz="0 0 0.2" rpy="0.1 0.2 0.3"/>
      <mass value="3.0"/>
      <inertia ixx="0.05" ixy="0.001" ixz="-0.002" iyy="0.04" iyz="0.003" izz="0.03"/>
    </inertial>
  </link>
  <link name="left">
    <inertial>
      <origin xyz="0.1 0.2 0" rpy="0 0 0.5"/>
      <mass value="1.2"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.012" iyz="0" izz="0.008"/>
    </inertial>
  </link>
  <link name="left_tool">
    <inertial>
      <origin xyz="0 0.05 0.02" rpy="0.3 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.0025"/>
    </inertial>
  </link>
  <link name="left_slider">
    <inertial>
      <origin xyz="0.02 0 0.05"/>
      <mass value="0.5"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.0015"/>
    </inertial>
  </link>
  <link name="right">
    <inertial>
      <origin xyz="0 -0.25 0.05"/>
      <mass value="0.9"/>
      <inertia ixx="0.02" ixy="0.001" ixz="0" iyy="0.006" iyz="0" izz="0.019"/>
    </inertial>
  </link>
  <link name="right_wheel">
    <inertial>
      <origin xyz="0.01 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0003" iyz="0" izz="0.0003"/>
    </inertial>
  </link>
  <joint name="yaw" type="revolute">
    <parent link="base"/><child link="torso"/>
    <origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="50" velocity="3"/>
    <dynamics damping="0.5" friction="0.2"/>
  </joint>
  <joint name="left_pitch" type="revolute">
    <parent link="torso"/><child link="left"/>
    <origin xyz="0 0.15 0.4" rpy="0.4 0 0"/>
    <axis xyz="0.3 0.5 -0.8"/>
    <limit lower="-2" upper="2" effort="30" velocity="3"/>
  </joint>
  <joint name="left_tool_mount" type="fixed">
    <parent link="left"/><child link="left_tool"/>
    <origin xyz="0.3 0 0" rpy="0 0.5 0"/>
  </joint>
  <joint name="left_slide" type="prismatic">
    <parent link="left_tool"/><child link="left_slider"/>
    <origin xyz="0.1 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.2" upper="0.2" effort="30" velocity="1"/>
  </joint>
  <joint name="right_pitch" type="revolute">
    <parent link="torso"/><child link="right"/>
    <origin xyz="0 -0.15 0.4" rpy="0 0.2 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2" upper="2" effort="30" velocity="3"/>
  </joint>
  <joint name="right_spin" type="continuous">
    <parent link="right"/><child link="right_wheel"/>
    <origin xyz="0 -0.5 0"/>
    <axis xyz="0 1 0"/>
  </joint>
</robot>
"#;

/// The branched fixture as a model.
pub fn branched() -> Model {
    delan_sim::model_from_str(BRANCHED_URDF, &UrdfOptions::new()).unwrap()
}

/// The bundled URDFs by the names of the robots built on them (delan_control::robots), with
/// the same loading options.
pub const BUNDLED: [&str; 4] = ["two-link", "two-link-g3", "wam7", "panda"];

/// A bundled URDF as a model, by robot name (see [`BUNDLED`]).
pub fn bundled(name: &str) -> delan_sim::Result<Model> {
    let (text, options) = match name {
        "two-link" => (robots::TWO_LINK_URDF, UrdfOptions::new()),
        "two-link-g3" => (
            robots::TWO_LINK_G3_URDF,
            UrdfOptions::new().gravity(Vec3::new(0.0, 0.0, -3.0)),
        ),
        "wam7" => (robots::WAM7_URDF, UrdfOptions::new()),
        "panda" => (robots::PANDA_URDF, UrdfOptions::new()),
        other => {
            return Err(delan_sim::Error::InvalidSetting(format!(
                "no bundled URDF for '{other}'"
            )))
        }
    };
    model_from_str(text, &options)
}

/// Every robot the identities are checked on: the four bundled ones and the branched tree.
pub fn all_models() -> Vec<(&'static str, Model)> {
    let mut v: Vec<(&'static str, Model)> =
        BUNDLED.iter().map(|&n| (n, bundled(n).unwrap())).collect();
    v.push(("branched", branched()));
    v
}
