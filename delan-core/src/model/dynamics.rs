//! The interface every model answers (inverse dynamics, and the torque decomposition where
//! the model has one).
use crate::error::Result;
use crate::nn::params::Params;
use crate::prior::ParamStage;
use candle_core::Tensor;

/// The torque decomposition tau = inertial + coriolis + gravity + tau_nc, each
/// (batch, n_dof).
#[derive(Clone, Debug)]
pub struct Decomposition {
    pub torque: Tensor,
    pub inertial: Tensor,
    pub coriolis: Tensor,
    pub gravity: Tensor,
    /// The named parts of the non-conservative term (friction, offset, residual); empty for
    /// a conservative model.
    pub non_conservative: Vec<(&'static str, Tensor)>,
}

/// The interface every model answers, so experiments swap models by name.
/// All inputs and outputs are (batch, n_dof) in the model's dtype.
pub trait InverseDynamics {
    /// Degrees of freedom.
    fn n_dof(&self) -> usize;

    /// tau = f^-1(q, qd, qdd).
    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor>;

    /// The public code's decomposition of any inverse model: g = f(q, 0, 0),
    /// c = f(q, qd, 0) - g, H qdd = f(q, 0, qdd) - g.
    fn decompose(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Decomposition> {
        let zero = qd.zeros_like()?;
        let gravity = self.inverse(q, &zero, &zero)?;
        let coriolis = (self.inverse(q, qd, &zero)? - &gravity)?;
        let inertial = (self.inverse(q, &zero, qdd)? - &gravity)?;
        let torque = self.inverse(q, qd, qdd)?;
        Ok(Decomposition {
            torque,
            inertial,
            coriolis,
            gravity,
            non_conservative: Vec::new(),
        })
    }

    /// The trainable parameters.
    fn params(&self) -> &Params;

    /// Forward dynamics qdd = f(q, qd, tau), differentiable in the weights, for a model
    /// that has one ([`InverseDynamics::has_forward`]); an error naming the model
    /// otherwise.
    fn forward(&self, _q: &Tensor, _qd: &Tensor, _tau: &Tensor) -> Result<Tensor> {
        Err(crate::Error::NoForwardModel {
            model: self.describe(),
        })
    }

    /// Whether [`InverseDynamics::inverse`] answers (false for a forward FF-NN, which maps
    /// (q, qd, tau) to qdd only).
    fn has_inverse(&self) -> bool {
        true
    }

    /// Whether [`InverseDynamics::forward`] answers: a DeLaN whose prior is affine in qdd,
    /// or a forward FF-NN.
    fn has_forward(&self) -> bool {
        false
    }

    /// The model as error messages name it (`delan (prior 'thesis')`, `ffnn`, a kind).
    fn describe(&self) -> String {
        "this model".into()
    }

    /// The mass matrix at (q, qd), (batch, n_dof, n_dof), for a model whose mass matrix is
    /// *not* positive definite by construction (the evaluation reports its smallest
    /// eigenvalue); `None` otherwise.
    fn unconstrained_mass_matrix(&self, _q: &Tensor, _qd: &Tensor) -> Result<Option<Tensor>> {
        Ok(None)
    }

    /// False for a model that predicts the torque only (the baseline kinds): evaluations
    /// then report no inertial / Coriolis / gravity errors (absent, not zero), and
    /// [`InverseDynamics::decompose`] is an error.
    fn has_decomposition(&self) -> bool {
        true
    }

    /// Parameter groups that start training late (staged training).
    fn stages(&self) -> Vec<ParamStage> {
        Vec::new()
    }

    /// tau with the penalty the model adds to its training loss, if any.
    fn inverse_for_training(
        &self,
        q: &Tensor,
        qd: &Tensor,
        qdd: &Tensor,
    ) -> Result<(Tensor, Option<crate::prior::Penalty>)> {
        Ok((self.inverse(q, qd, qdd)?, None))
    }
}
