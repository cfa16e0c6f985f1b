//! The catalog: everything a command resolves by name — the physics priors and model kinds
//! (a [`delan_core::Registry`]) and the robots (a [`RobotRegistry`]).
//!
//! It is built once, in `main` (`delan_bench::main_with(catalog)` for a crate of your own),
//! and handed by reference to every command, the online learner and the experiments. No
//! function falls back to the built-in entries: a checkpoint, profile or configuration that
//! names something the catalog lacks is an error naming it and listing what the catalog has.
//!
//! ```
//! use delan_control::Catalog;
//!
//! let catalog = Catalog::builtin();
//! // delan-core's priors and kinds, plus the kinds that need a rigid-body model.
//! assert!(catalog.registry.entry("friction").is_ok());
//! assert!(catalog.registry.model_entry("rne-residual").is_ok());
//! assert_eq!(catalog.robot("wam7")?.model()?.nv(), 7);
//! let e = catalog.robot("ur5").unwrap_err().to_string();
//! assert!(e.contains("unknown robot 'ur5'") && e.contains("wam7"), "{e}");
//! # Ok::<(), delan_control::Error>(())
//! ```
use crate::error::Result;
use crate::robots::{Robot, RobotFile, RobotRegistry};
use delan_core::learners::kinds::ModelEntry;
use delan_core::prior::PriorEntry;
use delan_core::Registry;
use std::borrow::Cow;

/// Priors, model kinds and robots by name.
#[derive(Clone, Debug, Default)]
pub struct Catalog {
    /// Priors and model kinds.
    pub registry: Registry,
    /// Robots.
    pub robots: RobotRegistry,
}

impl Catalog {
    /// The catalog delan ships: delan-core's priors and model kinds
    /// ([`Registry::core`]), the `rne-residual` kind, and the bundled robots
    /// ([`RobotRegistry::with_builtin`]). This is the one built-in catalog; every entry
    /// point of the `delan` binary and the Python package starts from it.
    pub fn builtin() -> Self {
        let mut registry = Registry::core();
        crate::rne_residual::register(&mut registry).expect("shipped names are distinct");
        Self {
            registry,
            robots: RobotRegistry::with_builtin(),
        }
    }

    /// Nothing at all: a catalog of only what the caller registers.
    pub fn empty() -> Self {
        Self::default()
    }

    /// Adds a prior; a name already taken is an error.
    pub fn register_prior(&mut self, entry: PriorEntry) -> Result<()> {
        Ok(self.registry.register(entry)?)
    }

    /// Adds a model kind; a name already taken (or reserved) is an error.
    pub fn register_model(&mut self, entry: ModelEntry) -> Result<()> {
        Ok(self.registry.register_model(entry)?)
    }

    /// Adds a robot; a name (or alias) already taken is an error.
    pub fn register_robot(&mut self, robot: Robot) -> Result<()> {
        self.robots.register(robot)
    }

    /// The robot called `name` (or with it as an alias); an unknown name is an error that
    /// lists the catalog's robots.
    pub fn robot(&self, name: &str) -> Result<&Robot> {
        self.robots.get(name)
    }

    /// The robot a run means: the robot of `file` (a URDF and its profile, whose learner
    /// prior is resolved through this catalog) if there is one, else the catalog's robot
    /// `name`.
    pub fn resolve_robot(&self, name: &str, file: Option<&RobotFile>) -> Result<Cow<'_, Robot>> {
        match file {
            Some(f) => Ok(Cow::Owned(Robot::from_urdf_file(
                &f.urdf,
                f.profile.as_deref(),
                &self.registry,
            )?)),
            None => Ok(Cow::Borrowed(self.robot(name)?)),
        }
    }

    /// The robots' names, comma separated (for `--help` and messages).
    pub fn robot_names(&self) -> String {
        self.robots.names().join(", ")
    }
}
