//! One module per subcommand.
pub mod bench;
pub mod dynamics;
pub mod import;
pub mod model_flags;
pub mod online;
pub mod priors;
pub mod train;
