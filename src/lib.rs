//! Deep Lagrangian Networks in Rust: the model ([`core`]), the rigid-body simulator
//! ([`sim`]) and the online-learning control loop ([`control`]) under one name.
pub use delan_control as control;
pub use delan_core as core;
pub use delan_sim as sim;
