//! The network building blocks: Lagrangian layers that carry their input derivatives
//! through the forward pass ([`layer`]), their activations ([`activation`]), the input
//! features ([`features`]) and the named, seeded parameter store every network and prior
//! draws its weights from ([`params`]). Priors ([`crate::prior`]) and models
//! ([`crate::model`]) are built from these.
pub mod activation;
pub mod features;
pub(crate) mod jet;
pub mod layer;
pub(crate) mod layer_op;
pub mod params;
