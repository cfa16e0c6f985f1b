//! Engineered-model error: every link's mass and inertia scaled by a seeded random factor,
//! for a nominal RNE model that is wrong the way a real one is, and for plants that differ
//! from the URDF.
use crate::error::{Error, Result};
use delan_sim::Model as SimModel;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Scales every link's mass and its inertia tensor about the centre of mass by one factor
/// `f = clamp(1 + sigma N(0, 1), 0.2, 5)` ([`delan_sim::Model::scale_link_inertias`]), the
/// factors drawn from ChaCha stream `stream` of `seed` (the RNE model uses stream 0, the
/// plant [`crate::config::PLANT_INERTIA_STREAM`]), one per link that declares an
/// `<inertial>`, in URDF file order. A positive factor on the mass and on the inertia about
/// the centre of mass keeps the link physically valid: the inertia stays positive definite
/// and keeps its triangle inequality. sigma = 0 changes nothing.
pub fn perturb_inertias(model: &mut SimModel, sigma: f64, seed: u64, stream: u64) -> Result<()> {
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(Error::Config(format!(
            "inertia perturbation {sigma} must be finite and non-negative"
        )));
    }
    if sigma == 0.0 {
        return Ok(());
    }
    let normal = Normal::new(0.0, sigma).map_err(|e| Error::Config(e.to_string()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    model.scale_link_inertias(|link| {
        if link.declared {
            (1.0 + normal.sample(&mut rng)).clamp(0.2, 5.0)
        } else {
            1.0
        }
    })?;
    Ok(())
}
