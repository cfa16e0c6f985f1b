//! One module per subcommand.
pub mod dynamics;
