//! Robots as a type: everything delan knows about a robot in one [`Robot`] value (its URDF
//! and loading options, PD gains, default online learner with its prior settings, cosine
//! trajectories and plant presets), found by name in a [`RobotRegistry`] that the simulated
//! plant, the control loop, the command line and the experiments all read.
//!
//! The bundled robots are one file each ([`two_link`], [`two_link_g3`], [`wam7`], [`panda`]);
//! a robot of your own is a URDF and an optional JSON profile ([`Robot::from_urdf_file`],
//! `delan online --urdf FILE --robot-profile FILE`), or one more file like those and one
//! [`RobotRegistry::register`] call (or [`crate::Catalog::register_robot`] from a crate of
//! your own).
//!
//! ```
//! let catalog = delan_control::Catalog::builtin();
//! let wam = catalog.robot("wam7")?;
//! let model = wam.model()?;
//! assert_eq!(model.nv(), 7);
//! assert_eq!(wam.gains()?.kp.len(), 7);
//! // The WAM's small wrist inertias need their own mass-matrix parametrisation.
//! assert_eq!(wam.learner.prior.mass().unwrap().eps, 1e-4);
//! assert!(wam.plant("wam-like")?.friction.is_some());
//! # Ok::<(), delan_control::Error>(())
//! ```
pub mod panda;
mod perturb;
pub mod two_link;
pub mod two_link_g3;
pub mod wam7;

pub use crate::config::RobotFile;
pub use perturb::perturb_inertias;

use crate::config::{Gains, LearnerConfig, PlantConfig};
use crate::error::{config_err, Error, Result};
use crate::trajectory::CosineSpec;
use delan_sim::spatial::Vec3;
use delan_sim::UrdfOptions;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;

use std::sync::OnceLock;

/// Everything delan knows about one robot.
#[derive(Clone, Debug, PartialEq)]
pub struct Robot {
    /// Registry name (`wam7`); names compare ignoring case, with `_` as `-`.
    pub name: String,
    /// Other names the registry accepts.
    pub aliases: Vec<String>,
    /// One line for `--help` and listings.
    pub about: String,
    /// The URDF text and how to load it.
    pub urdf: UrdfSource,
    /// Default PD gains; `None`: the robot has none and every run must give its own.
    pub gains: Option<Gains>,
    /// Default online learner. Its prior's mass-matrix parametrisation is the robot's
    /// ([`Robot::mass`]), which every prior with mass-matrix settings gets
    /// ([`Robot::prior`]).
    pub learner: LearnerConfig,
    /// Cosine trajectories (thesis 4.1); `None`: the robot has none.
    pub cosines: Option<CosineFamily>,
    /// Plant presets by name besides `nominal` (the URDF, frictionless, exact sensors).
    pub plants: BTreeMap<String, PlantConfig>,
}

/// A URDF and its loading options.
#[derive(Clone, Debug, PartialEq)]
pub struct UrdfSource {
    /// The URDF text.
    pub text: Cow<'static, str>,
    /// Base link, locked joints, gravity.
    pub options: UrdfOptions,
    /// Where the text came from (`bundled` or a file path), for messages.
    pub origin: String,
}

impl UrdfSource {
    /// A URDF compiled into the binary.
    pub fn bundled(text: &'static str, options: UrdfOptions) -> Self {
        Self {
            text: Cow::Borrowed(text),
            options,
            origin: "bundled".into(),
        }
    }
}

/// The cosine trajectories of a robot (thesis 4.1): trajectory `k` is
/// `q_i(t) = q0_i + A_i cos(2 pi w_ki beta t + sin(0.5 pi t))` on the joints `i` its frequency
/// row covers, the other joints still at `q0`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CosineFamily {
    /// Centre `q0` and amplitude `A`.
    pub centre: CosineCentre,
    /// Trajectory names (`cos_0`, ...) and their frequencies `w`, one per moving joint from the
    /// first.
    pub frequencies: Vec<(String, Vec<f64>)>,
}

/// Where cosines are centred and how far they swing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum CosineCentre {
    /// Given `q0` and `A` per joint.
    Fixed {
        /// Centre per joint, rad.
        q0: Vec<f64>,
        /// Amplitude per joint, rad.
        amplitude: Vec<f64>,
    },
    /// From the joint limits: `q0 = (upper + lower) / 2`, `A = (upper - lower) / divisor`.
    Limits {
        /// The limits' range over the amplitude.
        divisor: f64,
    },
}

impl CosineFamily {
    /// Frequencies drawn uniformly from [low, high] for `joints` joints, per set (prefix,
    /// count) in order: trajectories `prefix-00`, `prefix-01`, ... from one ChaCha8 stream
    /// seeded by `seed`, so the same arguments draw the same trajectories.
    pub fn draw_frequencies(
        sets: &[(&str, usize)],
        joints: usize,
        low: f64,
        high: f64,
        seed: u64,
    ) -> Vec<(String, Vec<f64>)> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        for (prefix, count) in sets {
            for k in 0..*count {
                let w = (0..joints).map(|_| rng.gen_range(low..=high)).collect();
                out.push((format!("{prefix}-{k:02}"), w));
            }
        }
        out
    }

    /// The trajectory names.
    pub fn names(&self) -> Vec<&str> {
        self.frequencies.iter().map(|(n, _)| n.as_str()).collect()
    }

    /// Cosine `name` at velocity scale `beta` on a robot with joint limits `lower`, `upper`.
    pub fn spec(&self, name: &str, beta: f64, lower: &[f64], upper: &[f64]) -> Result<CosineSpec> {
        let Some((label, omega)) = self.frequencies.iter().find(|(l, _)| l == name) else {
            return config_err(format!(
                "unknown cosine trajectory '{name}' ({})",
                self.names().join(", ")
            ));
        };
        let (q0, amplitude) = match &self.centre {
            CosineCentre::Fixed { q0, amplitude } => (q0.clone(), amplitude.clone()),
            CosineCentre::Limits { divisor } => {
                if lower.len() != upper.len() || lower.len() < omega.len() {
                    return config_err(format!(
                        "cosine '{name}' needs at least {} joint limits, got {}",
                        omega.len(),
                        lower.len().min(upper.len())
                    ));
                }
                if let Some(i) =
                    (0..lower.len()).find(|&i| !(lower[i].is_finite() && upper[i].is_finite()))
                {
                    return config_err(format!(
                        "cosine '{name}' is centred between the joint limits, and joint {i} \
                         has none (continuous)"
                    ));
                }
                (
                    lower
                        .iter()
                        .zip(upper)
                        .map(|(l, u)| 0.5 * (l + u))
                        .collect(),
                    lower
                        .iter()
                        .zip(upper)
                        .map(|(l, u)| (u - l) / divisor)
                        .collect(),
                )
            }
        };
        if q0.len() != amplitude.len() || q0.len() < omega.len() {
            return config_err(format!(
                "cosine '{name}': {} centres, {} amplitudes and {} frequencies do not fit",
                q0.len(),
                amplitude.len(),
                omega.len()
            ));
        }
        Ok(CosineSpec {
            label: label.clone(),
            q0,
            amplitude,
            omega: omega.clone(),
            beta,
        })
    }
}

impl Robot {
    /// The rigid-body model, loaded from the URDF.
    pub fn model(&self) -> Result<delan_sim::Model> {
        delan_sim::model_from_str(&self.urdf.text, &self.urdf.options).map_err(|e| {
            Error::Config(format!(
                "robot '{}' ({} URDF): {e}",
                self.name, self.urdf.origin
            ))
        })
    }

    /// The rigid-body model with every link's mass and inertia scaled by its own seeded
    /// factor ([`perturb_inertias`]); `sigma = 0` is [`Robot::model`].
    pub fn perturbed_model(&self, sigma: f64, seed: u64, stream: u64) -> Result<delan_sim::Model> {
        let mut model = self.model()?;
        perturb_inertias(&mut model, sigma, seed, stream)?;
        Ok(model)
    }

    /// The cosine trajectory `name` at velocity scale `beta` on `model` (this robot's model,
    /// whose joint limits centre the cosines of some robots).
    pub fn cosine(&self, name: &str, beta: f64, model: &delan_sim::Model) -> Result<CosineSpec> {
        self.cosines()?
            .spec(name, beta, &model.lower_limits(), &model.upper_limits())
    }

    /// The default PD gains, or an error saying the robot has none.
    pub fn gains(&self) -> Result<Gains> {
        match &self.gains {
            Some(g) => Ok(g.clone()),
            None => config_err(format!(
                "robot '{}' has no default PD gains (give them in its profile: \"gains\": \
                 {{\"kp\": [...], \"kd\": [...]}})",
                self.name
            )),
        }
    }

    /// The robot's mass-matrix parametrisation (its learner's prior's, else the default).
    pub fn mass(&self) -> delan_core::MassMatrixConfig {
        self.learner.prior.mass().unwrap_or_default()
    }

    /// The cosine trajectories, or an error saying the robot has none.
    pub fn cosines(&self) -> Result<&CosineFamily> {
        self.cosines.as_ref().ok_or_else(|| {
            Error::Config(format!(
                "robot '{}' has no cosine trajectories (bundled robots with them: {})",
                self.name,
                bundled()
                    .iter()
                    .filter(|r| r.cosines.is_some())
                    .map(|r| r.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })
    }

    /// Plant preset `name`: `nominal` or one of [`Robot::plants`].
    pub fn plant(&self, name: &str) -> Result<PlantConfig> {
        let key = key(name);
        if key == "nominal" || key == "none" {
            return Ok(PlantConfig::default());
        }
        match self.plants.iter().find(|(n, _)| key_matches(n, &key)) {
            Some((_, p)) => Ok(p.clone()),
            None => config_err(format!(
                "robot '{}' has no plant preset '{name}' ({})",
                self.name,
                self.plant_names().join(", ")
            )),
        }
    }

    /// `nominal` and the presets' names.
    pub fn plant_names(&self) -> Vec<&str> {
        std::iter::once("nominal")
            .chain(self.plants.keys().map(String::as_str))
            .collect()
    }

    /// Prior `name` of `registry` with the robot's mass-matrix parametrisation (where the
    /// prior keeps one: `mass`, or its base prior's `base.config.mass`) and then `overrides`
    /// (a `--prior-config` object) merged over its defaults.
    pub fn prior(
        &self,
        registry: &delan_core::Registry,
        name: &str,
        overrides: Option<&serde_json::Value>,
    ) -> Result<delan_core::PriorConfig> {
        // The entry's default settings as written, not a resolved (built) prior: the prior
        // is built once, below, with the robot's mass matrix and the overrides.
        let defaults = (registry.entry(name)?.default_config)();
        let mass = serde_json::to_value(self.mass()).map_err(|e| Error::Config(e.to_string()))?;
        let mut settings = serde_json::json!({});
        if defaults.get("mass").is_some() {
            settings["mass"] = mass;
        } else if defaults.pointer("/base/config/mass").is_some() {
            settings["base"] = serde_json::json!({ "config": { "mass": mass } });
        }
        if let Some(o) = overrides {
            delan_core::prior::registry::merge(&mut settings, o);
        }
        Ok(registry.resolve(name, Some(&settings))?)
    }

    /// Whether `name` is this robot's name or one of its aliases.
    pub fn is_named(&self, name: &str) -> bool {
        let k = key(name);
        key_matches(&self.name, &k) || self.aliases.iter().any(|a| key_matches(a, &k))
    }

    /// A robot of your own: the URDF at `urdf` with the settings of an optional JSON
    /// `profile` ([`RobotProfile`]; without one: no gains, cosines or presets, the default
    /// learner), the learner's prior resolved through `registry`. The name is the
    /// profile's, else the URDF's `<robot name>`.
    pub fn from_urdf_file(
        urdf: &Path,
        profile_file: Option<&Path>,
        registry: &delan_core::Registry,
    ) -> Result<Robot> {
        let text = std::fs::read_to_string(urdf).map_err(|source| Error::Io {
            path: urdf.to_path_buf(),
            source,
        })?;
        let profile = match profile_file {
            Some(p) => RobotProfile::read(p)?,
            None => RobotProfile::default(),
        };
        let options = profile.urdf_options()?;
        let mut learner = profile.learner.clone().unwrap_or_default();
        // The profile's prior settings go over the prior's defaults and are checked strictly
        // here: `PriorConfig::mass` would read a partial `mass` object as none at all.
        let where_ = profile_path(profile_file);
        learner.prior = registry
            .resolve(&learner.prior.name, Some(&learner.prior.config))
            .map_err(|e| Error::Config(format!("robot profile {where_}: learner.prior: {e}")))?;
        let model = delan_sim::model_from_str(&text, &options)
            .map_err(|e| Error::Config(format!("{}: {e}", urdf.display())))?;
        let name = profile
            .name
            .clone()
            .unwrap_or_else(|| model.name().to_string());
        let robot = Robot {
            about: profile
                .about
                .clone()
                .unwrap_or_else(|| format!("{} (from {})", model.name(), urdf.display())),
            name,
            aliases: Vec::new(),
            urdf: UrdfSource {
                text: Cow::Owned(text),
                options,
                origin: urdf.display().to_string(),
            },
            gains: profile.gains,
            learner,
            cosines: profile.cosines,
            plants: profile.plants,
        };
        robot.validate()?;
        Ok(robot)
    }

    /// Checks what can be checked without a run: the URDF loads, the gains, plant presets
    /// and the learner's mass-matrix settings fit the robot, every cosine builds.
    pub fn validate(&self) -> Result<()> {
        let model = self.model()?;
        let n = model.nv();
        let named = |what: &str, e: Error| {
            let e = match e {
                Error::Config(m) => m,
                other => other.to_string(),
            };
            Error::Config(format!("robot '{}' {what}: {e}", self.name))
        };
        if let Some(g) = &self.gains {
            g.validate(n).map_err(|e| named("gains", e))?;
        }
        for (name, p) in &self.plants {
            p.validate(n)
                .map_err(|e| named(&format!("plant preset '{name}'"), e))?;
        }
        if let Some(m) = self.learner.prior.mass() {
            m.validate().map_err(|e| named("learner", e.into()))?;
        }
        if let Some(c) = &self.cosines {
            let (lo, hi) = (model.lower_limits(), model.upper_limits());
            for (name, _) in &c.frequencies {
                c.spec(name, 0.1, &lo, &hi)
                    .map_err(|e| named("cosines", e))?;
            }
        }
        Ok(())
    }
}

/// The JSON profile of a robot of your own (`--robot-profile FILE`); every field optional,
/// unknown fields are errors:
///
/// ```json
/// {
///   "name": "my-arm",
///   "gravity": [0, 0, -9.81], "base_link": "base", "lock": ["gripper_joint"],
///   "gains": { "kp": [100, 50], "kd": [10, 5] },
///   "learner": { "lr": 0.001, "width": 32,
///                "prior": { "name": "energy", "config": { "mass": { "eps": 0.001 } } } },
///   "cosines": { "centre": { "limits": { "divisor": 6 } },
///                "frequencies": [["cos_0", [2, 5]], ["cos_1", [3, 7]]] },
///   "plants": { "rough": { "friction": { "viscous": [0.5, 0.5], "coulomb": [1, 1] } } }
/// }
/// ```
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotProfile {
    /// Registry name (default: the URDF's `<robot name>`).
    pub name: Option<String>,
    /// One line describing it.
    pub about: Option<String>,
    /// Gravity in the base frame, m/s^2 (default `(0, 0, -9.81)`).
    pub gravity: Option<[f64; 3]>,
    /// The link used as the fixed base (default: the URDF's root).
    pub base_link: Option<String>,
    /// Joints locked at 0.
    pub lock: Vec<String>,
    /// Default PD gains.
    pub gains: Option<Gains>,
    /// Default online learner (fields not given keep [`LearnerConfig::default`]).
    pub learner: Option<LearnerConfig>,
    /// Cosine trajectories.
    pub cosines: Option<CosineFamily>,
    /// Plant presets by name.
    pub plants: BTreeMap<String, PlantConfig>,
}

impl RobotProfile {
    /// Reads a profile file; errors name the file.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_str(&text)
            .map_err(|e| Error::Config(format!("robot profile {}: {e}", path.display())))
    }

    /// The URDF loading options the profile states.
    pub fn urdf_options(&self) -> Result<UrdfOptions> {
        let mut o = UrdfOptions::new();
        if let Some(g) = self.gravity {
            if !g.iter().all(|x| x.is_finite()) {
                return config_err(format!("robot profile: gravity {g:?} is not finite"));
            }
            o = o.gravity(Vec3::from(g));
        }
        if let Some(b) = &self.base_link {
            o = o.base_link(b.clone());
        }
        for j in &self.lock {
            o = o.lock(j.clone());
        }
        Ok(o)
    }
}

/// Robots by name.
#[derive(Clone, Debug, Default)]
pub struct RobotRegistry {
    robots: Vec<Robot>,
}

impl RobotRegistry {
    /// No robots.
    pub fn new() -> Self {
        Self::default()
    }

    /// The bundled robots: two-link, two-link-g3, wam7, panda.
    pub fn with_builtin() -> Self {
        Self {
            robots: vec![
                two_link::robot(),
                two_link_g3::robot(),
                wam7::robot(),
                panda::robot(),
            ],
        }
    }

    /// Adds a robot; a name (or alias) already taken is an error.
    pub fn register(&mut self, robot: Robot) -> Result<()> {
        for n in std::iter::once(&robot.name).chain(&robot.aliases) {
            if let Some(other) = self.robots.iter().find(|r| r.is_named(n)) {
                return config_err(format!(
                    "robot name '{n}' is taken by robot '{}'",
                    other.name
                ));
            }
        }
        self.robots.push(robot);
        Ok(())
    }

    /// The robot called `name` (or with it as an alias).
    pub fn get(&self, name: &str) -> Result<&Robot> {
        self.robots
            .iter()
            .find(|r| r.is_named(name))
            .ok_or_else(|| {
                Error::Config(format!(
                    "unknown robot '{name}' (known: {}; a URDF of your own: --urdf FILE)",
                    self.names().join(", ")
                ))
            })
    }

    /// The registered names, in registration order.
    pub fn names(&self) -> Vec<&str> {
        self.robots.iter().map(|r| r.name.as_str()).collect()
    }

    /// The registered robots.
    pub fn iter(&self) -> impl Iterator<Item = &Robot> {
        self.robots.iter()
    }
}

/// The bundled robots, built once: what the `rne-residual` kind's `robot` setting names
/// (a model kind's settings are resolved without the catalog). Everything else reads robots
/// from the [`crate::Catalog`] it is handed.
pub(crate) fn bundled() -> &'static RobotRegistry {
    static BUNDLED: OnceLock<RobotRegistry> = OnceLock::new();
    BUNDLED.get_or_init(RobotRegistry::with_builtin)
}

/// A profile's path for messages (`(none)` without one).
fn profile_path(p: Option<&Path>) -> String {
    p.map_or_else(|| "(none)".to_string(), |p| p.display().to_string())
}

/// Lower case, trimmed, `_` as `-`.
fn key(name: &str) -> String {
    name.trim().to_ascii_lowercase().replace('_', "-")
}

fn key_matches(name: &str, key_: &str) -> bool {
    key(name) == key_
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bundled_robot_is_consistent() {
        for r in bundled().iter() {
            r.validate().unwrap();
            assert!(r.gains.is_some(), "{}", r.name);
        }
        assert_eq!(
            bundled().names(),
            ["two-link", "two-link-g3", "wam7", "panda"]
        );
    }

    #[test]
    fn names_ignore_case_and_underscores() {
        assert_eq!(bundled().get("Two_Link").unwrap().name, "two-link");
        assert_eq!(bundled().get("panda-arm").unwrap().name, "panda");
        let e = bundled().get("r2d2").unwrap_err().to_string();
        assert!(e.contains("r2d2") && e.contains("wam7"), "{e}");
    }

    #[test]
    fn a_taken_name_is_refused() {
        let mut reg = RobotRegistry::with_builtin();
        let mut r = two_link::robot();
        r.aliases = vec!["WAM7".into()];
        r.name = "mine".into();
        assert!(reg.register(r).unwrap_err().to_string().contains("wam7"));
    }

    #[test]
    fn plant_presets_by_name() {
        let wam = bundled().get("wam7").unwrap();
        assert_eq!(wam.plant("wam_like").unwrap(), wam.plants["wam-like"]);
        assert!(wam.plant("nominal").unwrap().is_nominal());
        let e = bundled()
            .get("two-link")
            .unwrap()
            .plant("wam-like")
            .unwrap_err()
            .to_string();
        assert!(e.contains("nominal"), "{e}");
    }

    #[test]
    fn bundled_settings_are_the_ones_the_experiments_used() {
        // The numbers the runs before the registry used (config.rs, runner.rs).
        let wam = bundled().get("wam7").unwrap();
        assert_eq!(wam.learner.training.lr, 1e-2);
        assert_eq!(wam.learner.joints, Some(vec![0, 1, 2, 3]));
        let m = wam.mass();
        assert_eq!((m.eps, m.diag_shift), (1e-4, -3.0));
        assert_eq!(
            bundled().get("two-link").unwrap().learner,
            LearnerConfig::default()
        );
        // The Panda: the default learner with the WAM's mass-matrix parametrisation (its
        // wrist is as light; changed 2026-12-24, BENCH-CHANGELOG.md).
        let panda = &bundled().get("panda").unwrap().learner;
        assert_eq!(panda.prior.mass(), Some(super::wam7::mass()));
        assert_eq!(
            LearnerConfig {
                prior: LearnerConfig::default().prior,
                ..panda.clone()
            },
            LearnerConfig::default()
        );
        assert_eq!(
            bundled().get("two-link-g3").unwrap().gains,
            bundled().get("two-link").unwrap().gains
        );
        let model = wam.model().unwrap();
        let c = wam.cosine("cos_1", 0.1, &model).unwrap();
        let (lo, hi) = (model.lower_limits(), model.upper_limits());
        assert_eq!(c.omega, [7.0, 3.0, 5.0, 2.0]);
        assert_eq!(c.q0[6], 0.5 * (lo[6] + hi[6]));
        assert_eq!(c.amplitude[2], (hi[2] - lo[2]) / 6.0);
        let two = bundled().get("two-link").unwrap();
        let c = two.cosine("cos_0", 0.2, &two.model().unwrap()).unwrap();
        assert_eq!(c.q0, [-0.3, -0.1]);
        assert_eq!(
            c.amplitude,
            [0.3 * std::f64::consts::PI, 0.5 * std::f64::consts::PI]
        );
        assert_eq!((c.omega.as_slice(), c.beta), (&[2.0, 5.0][..], 0.2));
        let e = bundled()
            .get("panda")
            .unwrap()
            .cosines()
            .unwrap_err()
            .to_string();
        assert!(e.contains("panda") && e.contains("wam7"), "{e}");
    }

    #[test]
    fn a_robot_of_your_own_from_a_urdf_and_a_profile() {
        let dir = std::env::temp_dir().join(format!("delan-robot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let urdf = dir.join("arm.urdf");
        std::fs::write(&urdf, delan_sim::robots::TWO_LINK_G3_URDF).unwrap();
        let profile = dir.join("arm.json");
        std::fs::write(
            &profile,
            r#"{"name": "my-arm", "gravity": [0, 0, -3],
                "gains": {"kp": [1, 2], "kd": [0.1, 0.2]},
                "learner": {"lr": 0.004,
                            "prior": {"name": "energy", "config": {"mass": {"eps": 0.002}}}},
                "cosines": {"centre": {"fixed": {"q0": [0, 0], "amplitude": [0.5, 0.5]}},
                            "frequencies": [["cos_0", [2, 5]], ["cos_1", [3, 7]]]}}"#,
        )
        .unwrap();
        let file = RobotFile {
            urdf: urdf.clone(),
            profile: Some(profile.clone()),
        };
        let r = crate::Catalog::builtin()
            .resolve_robot("ignored", Some(&file))
            .unwrap()
            .into_owned();
        assert_eq!(r.name, "my-arm");
        assert_eq!(r.gains().unwrap().kp, [1.0, 2.0]);
        assert_eq!(r.learner.training.lr, 0.004);
        assert_eq!(
            r.learner.network.width,
            LearnerConfig::default().network.width
        );
        // A partial mass-matrix setting is merged over the prior's defaults.
        let mass = r.mass();
        assert_eq!(mass.eps, 0.002);
        assert_eq!(
            mass.diag_shift,
            delan_core::MassMatrixConfig::default().diag_shift
        );
        // Gravity from the profile: the same model as the bundled two-link-g3.
        assert_eq!(
            r.model().unwrap(),
            bundled().get("two-link-g3").unwrap().model().unwrap()
        );
        assert_eq!(r.cosines().unwrap().names(), ["cos_0", "cos_1"]);

        // Without a profile: the URDF's name, no gains.
        let bare = Robot::from_urdf_file(&urdf, None, &crate::Catalog::builtin().registry).unwrap();
        let e = bare.gains().unwrap_err().to_string();
        assert!(e.contains("no default PD gains"), "{e}");

        // Errors name what is wrong.
        let bad = |text: &str, want: &[&str]| {
            std::fs::write(&profile, text).unwrap();
            let e =
                Robot::from_urdf_file(&urdf, Some(&profile), &crate::Catalog::builtin().registry)
                    .unwrap_err()
                    .to_string();
            for w in want {
                assert!(e.contains(w), "{w} not in {e}");
            }
        };
        bad(
            r#"{"gains": {"kp": [1, 2, 3], "kd": [1, 2, 3]}}"#,
            &["gains", "3", "2 joints"],
        );
        bad(r#"{"gains": {"kp": [1, 2]}}"#, &["arm.json", "kd"]);
        bad(r#"{"gian": {}}"#, &["arm.json", "gian"]);
        bad(
            r#"{"learner": {"prior": {"name": "energy", "config": {"mas": {}}}}}"#,
            &["arm.json", "learner.prior", "mas"],
        );
        bad(r#"{"lock": ["elbow"]}"#, &["arm.urdf", "elbow"]);
        bad(
            r#"{"plants": {"rough": {"friction": {"viscous": [1], "coulomb": [1]}}}}"#,
            &["plant preset 'rough'", "viscous"],
        );
        bad(
            r#"{"cosines": {"centre": {"limits": {"divisor": 6}}, "frequencies": [["c", [1, 2, 3]]]}}"#,
            &["cosines", "3 joint limits, got 2"],
        );
        let e = Robot::from_urdf_file(
            &dir.join("none.urdf"),
            None,
            &crate::Catalog::builtin().registry,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("none.urdf"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Misspelt fields anywhere in a profile are refused by name, with the file: before,
    /// `learner` (flattened, so serde's `deny_unknown_fields` was not on it), `plants` and
    /// `gains` dropped them and the run went on with the defaults.
    #[test]
    fn a_robot_profile_refuses_unknown_fields_in_learner_plants_and_gains() {
        let dir = std::env::temp_dir().join(format!("delan-profile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let profile = dir.join("typo.json");
        let read = |text: &str| {
            std::fs::write(&profile, text).unwrap();
            RobotProfile::read(&profile)
        };
        for (text, field) in [
            (r#"{"learner": {"widht": 8}}"#, "widht"),
            (
                r#"{"learner": {"lr": 0.01, "lerning_rate": 5.0}}"#,
                "lerning_rate",
            ),
            (
                r#"{"learner": {"depth": 3, "sample_strid": 2}}"#,
                "sample_strid",
            ),
            (
                r#"{"plants": {"rough": {"inertia_perturbaton": 0.1}}}"#,
                "inertia_perturbaton",
            ),
            (
                r#"{"plants": {"rough": {"friction": {"viscous": [1], "coulomb": [1], "stribek": [1]}}}}"#,
                "stribek",
            ),
            (
                r#"{"plants": {"n": {"noise": {"q_std": 0, "qd_std": 0, "qdd_std": 0, "tau_std": 1}}}}"#,
                "tau_std",
            ),
            (r#"{"gains": {"kp": [1], "kd": [1], "ki": [1]}}"#, "ki"),
        ] {
            let e = read(text).unwrap_err().to_string();
            assert!(
                e.contains("typo.json") && e.contains(&format!("unknown field `{field}`")),
                "{text}: {e}"
            );
        }
        // What is spelt right still reads, partial learners over the defaults.
        let p = read(r#"{"learner": {"width": 8, "lr": 0.5, "f64": true}}"#).unwrap();
        let l = p.learner.unwrap();
        assert_eq!((l.network.width, l.training.lr, l.f64), (8, 0.5, true));
        assert_eq!(l.network.depth, LearnerConfig::default().network.depth);
        assert_eq!(l.prior, LearnerConfig::default().prior);
        // Everything the types write reads back: no field is refused that they know.
        let mut full = RobotProfile {
            name: Some("x".into()),
            gains: bundled().get("two-link").unwrap().gains.clone(),
            learner: Some(super::wam7::learner()),
            ..RobotProfile::default()
        };
        full.plants
            .insert("wam-like".into(), super::wam7::wam_like());
        full.plants.insert(
            "noisy".into(),
            PlantConfig {
                noise: Some(crate::config::NoiseSpec {
                    q_std: 1e-3,
                    qd_std: 1e-2,
                    qdd_std: 0.0,
                }),
                ..PlantConfig::default()
            },
        );
        let back = read(&serde_json::to_string(&full).unwrap()).unwrap();
        assert_eq!(back, full);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
