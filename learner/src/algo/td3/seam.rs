//! TD3 on the [`Algorithm`] seam: what the trainer, the checkpoints and the export see of it.

use protocol::policy_file::NamedTensor;

use super::{ActorStates, Td3Config, Td3State, update};
use crate::algo::{AlgoError, Algorithm, PolicyDims, Refusal, Scalar, Section, UpdateReport};
use crate::checks::RangeError;
use crate::batch::TransitionBatch;

/// TD3's named scalars (cleanrl's names, `docs/metrics.md`).
pub const QF_LOSS: &str = "losses/qf_loss";
pub const QF1_VALUES: &str = "losses/qf1_values";
pub const ACTOR_LOSS: &str = "losses/actor_loss";

/// TD3's scalars and what each is: the metrics table's rows.
pub const SCALARS: [(&str, &str); 3] = [
    (QF_LOSS, "TD3: both critics' loss (Eq. 5, the sum of the two mean squared TD errors), mean over the interval's updates"),
    (QF1_VALUES, "TD3: mean `Q_1` over the batch, mean over the interval's updates"),
    (ACTOR_LOSS, "TD3: the actor's loss (`-Q_1`), mean over the interval's delayed actor updates"),
];

/// The divergence guard's names for TD3's two steps.
const CRITIC: &str = "critic steps";
const ACTOR: &str = "actor steps";

impl Td3State {
    /// Restores a state written by [`Td3State::to_bytes`] if it was written with this state's
    /// config, critics, width and sizes; otherwise an error naming what differs (the state as
    /// `label`'s: TD3, DDPG) and nothing changes.
    pub(crate) fn load_checked(&mut self, bytes: &[u8], label: &str) -> Result<(), AlgoError> {
        let state = Td3State::from_bytes(bytes)?;
        if state.critics() != self.critics() {
            return Err(format!("the {label} state has {} critics, this run's {label} has {}", state.critics(), self.critics()).into());
        }
        if state.config() != self.config() {
            return Err(format!("the {label} state's config differs from this run's: {:?} vs {:?}", state.config(), self.config()).into());
        }
        if state.hidden() != self.hidden() {
            return Err(format!("the {label} state's config differs from this run's: policy.hidden {} vs {}", state.hidden(), self.hidden()).into());
        }
        if state.dims() != self.dims() {
            return Err(format!("the {label} state's sizes differ from this run's: {:?} vs {:?}", state.dims(), self.dims()).into());
        }
        *self = state;
        Ok(())
    }
}

impl Section for Td3Config {
    fn validate(&self) -> Result<(), RangeError> {
        Td3Config::validate(self)
    }

    fn acting_noise(&self) -> (f32, protocol::snapshot::NoiseUnit) {
        (self.exploration_noise, self.noise_unit)
    }

    fn build(&self, hidden: usize, dims: PolicyDims, b: f32, seed: u64) -> Result<Box<dyn Algorithm + Send>, AlgoError> {
        Ok(Box::new(Td3State::new(self.clone(), hidden, dims, b, seed)?))
    }
}

impl Algorithm for Td3State {
    fn name(&self) -> &'static str {
        "td3"
    }

    fn n_updates(&self) -> u64 {
        Td3State::n_updates(self)
    }

    fn set_range(&mut self, b: f32) -> Result<(), AlgoError> {
        Ok(Td3State::set_range(self, b)?)
    }

    fn update(&mut self, batch: &mut TransitionBatch, report: &mut UpdateReport) -> Result<(), AlgoError> {
        report.clear();
        if self.config().actor_states == ActorStates::EveryStep {
            // DynE's actor update: at every sampled state, as if a chunk started there.
            let TransitionBatch { s_t, s_i, .. } = batch;
            if s_t.len() == s_i.len() {
                s_t.copy_from_slice(s_i);
            }
        }
        let m = update(self, batch)?;
        match m.refused {
            // Nothing of this update was applied.
            Some(r) if r.critic() => {
                report.refused = Some(Refusal { part: CRITIC, why: r.to_string() });
                return Ok(());
            }
            Some(r) => report.refused = Some(Refusal { part: ACTOR, why: r.to_string() }),
            None => {}
        }
        report.applied.push(CRITIC);
        report.scalars.push(Scalar::new(QF_LOSS, m.critic_loss));
        report.scalars.push(Scalar::new(QF1_VALUES, m.q1_mean));
        if let (Some(actor_loss), None) = (m.actor_loss, m.refused) {
            report.applied.push(ACTOR);
            report.scalars.push(Scalar::new(ACTOR_LOSS, actor_loss));
        }
        Ok(())
    }

    fn discount(&self) -> f32 {
        self.config.gamma
    }

    fn policy_layout(&self) -> protocol::snapshot::PolicyLayout {
        protocol::snapshot::PolicyLayout::deterministic(&[self.hidden(), self.hidden()])
    }

    fn export_policy(&self, out: &mut [f32]) -> Result<(), AlgoError> {
        let policy = self.policy_flat();
        if out.len() != policy.params.len() {
            return Err(format!(
                "the snapshot's policy section holds {} values, TD3's policy has {}",
                out.len(),
                policy.params.len()
            )
            .into());
        }
        out.copy_from_slice(&policy.params);
        Ok(())
    }

    fn non_finite_part(&self) -> Option<&'static str> {
        Td3State::non_finite_part(self)
    }

    fn poison(&mut self, part: &str) -> Result<(), AlgoError> {
        let actor = match part {
            "actor" => true,
            "critic" => false,
            other => return Err(format!("TD3 has no part {other:?} to poison (critic, actor)").into()),
        };
        Ok(Td3State::poison(self, actor)?)
    }

    fn state_to_bytes(&self) -> Result<Vec<u8>, AlgoError> {
        Ok(self.to_bytes()?)
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), AlgoError> {
        self.load_checked(bytes, "TD3")
    }

    fn extra_tensors(&self) -> (Vec<NamedTensor>, &'static str) {
        (crate::algo::nets::critic_tensors((0..self.critics()).map(|c| self.critic_flat(c))), "obs,z,i/k")
    }
}
