//! What goes to disk: checkpoints ([`checkpoint`]: a trained model as a directory) and
//! the atomic, locked writes every output of the workspace goes through ([`artifact`]).
pub mod artifact;
pub mod checkpoint;
