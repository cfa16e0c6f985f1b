//! delan-sim's articulated-body algorithm as a [`ForwardStep`], so that a rigid-body model
//! (true or with perturbed parameters) rolls out through the same integrators as a learned
//! model ([`delan_core::rollout`]): the reference of rollout errors and of the model-
//! predictive controller's ground-truth row.
use delan_core::rollout::ForwardStep;
use delan_sim::algorithms::aba::aba;
use delan_sim::data::Data;
use delan_sim::friction::Friction;
use delan_sim::model::Model;

/// qdd = M(q)^-1 (tau - tau_f(qd) - c(q, qd) - g(q)) by ABA, with optional joint friction
/// tau_f (delan-sim's model of it).
pub struct RigidStep {
    model: Model,
    data: Data,
    friction: Option<Friction>,
    tau: Vec<f64>,
    tf: Vec<f64>,
}

impl RigidStep {
    /// The frictionless rigid body `model`.
    pub fn new(model: Model) -> Self {
        let data = Data::new(&model);
        let n = model.nv();
        Self {
            model,
            data,
            friction: None,
            tau: vec![0.0; n],
            tf: vec![0.0; n],
        }
    }

    /// With joint friction subtracted from the applied torque.
    pub fn with_friction(mut self, friction: Friction) -> Self {
        self.friction = Some(friction);
        self
    }

    /// The rigid-body model.
    pub fn model(&self) -> &Model {
        &self.model
    }
}

impl ForwardStep for RigidStep {
    fn n_dof(&self) -> usize {
        self.model.nv()
    }

    fn accelerations(
        &mut self,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> delan_core::Result<()> {
        let n = self.model.nv();
        for s in 0..q.len() / n {
            let r = s * n..(s + 1) * n;
            self.tau.copy_from_slice(&tau[r.clone()]);
            if let Some(f) = &self.friction {
                f.torque_into(&qd[r.clone()], &mut self.tf);
                for (t, f) in self.tau.iter_mut().zip(&self.tf) {
                    *t -= f;
                }
            }
            let a = aba(
                &self.model,
                &mut self.data,
                &q[r.clone()],
                &qd[r.clone()],
                &self.tau,
            );
            qdd[r].copy_from_slice(a.as_slice());
        }
        Ok(())
    }
}
