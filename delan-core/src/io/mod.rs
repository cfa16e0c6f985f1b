//! What goes to disk: checkpoints ([`checkpoint`]: a trained model as a directory), the
//! atomic, locked writes every output of the workspace goes through ([`artifact`]) and the
//! checks of a command's paths before any work ([`preflight`]).
pub mod artifact;
pub mod checkpoint;
pub mod preflight;
