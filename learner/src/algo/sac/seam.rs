//! SAC on the [`Algorithm`] seam: what the trainer, the checkpoints and the export see of it.

use protocol::policy_file::NamedTensor;
use protocol::snapshot::{NoiseUnit, PolicyHead, PolicyLayout};

use super::{SacConfig, SacState, update};
use crate::algo::td3::seam::{ACTOR_LOSS, QF1_VALUES, QF_LOSS};
use crate::algo::{AlgoError, Algorithm, PolicyDims, Refusal, Scalar, Section, UpdateReport};
use crate::batch::TransitionBatch;
use crate::checks::RangeError;

/// SAC's own scalars (cleanrl's names); the critic and actor losses share TD3's names.
pub const ALPHA: &str = "losses/alpha";
pub const ALPHA_LOSS: &str = "losses/alpha_loss";
pub const ENTROPY: &str = "losses/entropy";

/// SAC's scalars and what each is: the metrics table's rows.
pub const SCALARS: [(&str, &str); 6] = [
    (QF_LOSS, "SAC: both critics' loss (the sum of the two mean squared soft TD errors), mean over the interval's updates"),
    (QF1_VALUES, "SAC: mean `Q_1` over the batch, mean over the interval's updates"),
    (ACTOR_LOSS, "SAC: the actor's loss (`α log π − min Q`), mean over the interval's updates"),
    (ALPHA, "SAC: the temperature `α` the updates used, mean over the interval's updates"),
    (ALPHA_LOSS, "SAC: the temperature's loss (`−α (log π + H̄)`), mean over the interval's updates with `sac.autotune`"),
    (ENTROPY, "SAC: the policy's entropy estimate, `−log π` of its draw at `s_t`, in the latent's units (the target is `sac.target_entropy_per_dim · latent_dim`), mean over the interval's updates"),
];

const CRITIC: &str = "critic steps";
const ACTOR: &str = "actor steps";

impl Section for SacConfig {
    fn validate(&self) -> Result<(), RangeError> {
        SacConfig::validate(self)
    }

    /// None: a squashed Gaussian head explores by its own draw, which the actors make.
    fn acting_noise(&self) -> (f32, NoiseUnit) {
        (0.0, NoiseUnit::B)
    }

    fn build(&self, hidden: usize, dims: PolicyDims, b: f32, seed: u64) -> Result<Box<dyn Algorithm + Send>, AlgoError> {
        Ok(Box::new(SacState::new(self.clone(), hidden, dims, b, seed)?))
    }
}

impl Algorithm for SacState {
    fn name(&self) -> &'static str {
        "sac"
    }

    fn n_updates(&self) -> u64 {
        SacState::n_updates(self)
    }

    fn set_range(&mut self, b: f32) -> Result<(), AlgoError> {
        Ok(SacState::set_range(self, b)?)
    }

    fn update(&mut self, batch: &mut TransitionBatch, report: &mut UpdateReport) -> Result<(), AlgoError> {
        report.clear();
        let m = update(self, batch)?;
        match m.refused {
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
        report.scalars.push(Scalar::new(ALPHA, m.alpha));
        if let (Some(actor_loss), None) = (m.actor_loss, m.refused) {
            report.applied.push(ACTOR);
            report.scalars.push(Scalar::new(ACTOR_LOSS, actor_loss));
            if let Some(entropy) = m.entropy {
                report.scalars.push(Scalar::new(ENTROPY, entropy));
            }
            if let Some(alpha_loss) = m.alpha_loss {
                report.scalars.push(Scalar::new(ALPHA_LOSS, alpha_loss));
            }
        }
        Ok(())
    }

    fn discount(&self) -> f32 {
        self.config().gamma
    }

    /// A squashed Gaussian head over two ReLU layers of `policy.hidden`.
    fn policy_layout(&self) -> PolicyLayout {
        PolicyLayout::deterministic(&[self.hidden(), self.hidden()]).with_head(PolicyHead::SquashedGaussian)
    }

    fn export_policy(&self, out: &mut [f32]) -> Result<(), AlgoError> {
        let policy = self.policy_flat();
        if out.len() != policy.params.len() {
            return Err(format!("the snapshot's policy section holds {} values, SAC's policy has {}", out.len(), policy.params.len()).into());
        }
        out.copy_from_slice(&policy.params);
        Ok(())
    }

    fn non_finite_part(&self) -> Option<&'static str> {
        SacState::non_finite_part(self)
    }

    fn poison(&mut self, part: &str) -> Result<(), AlgoError> {
        let actor = match part {
            "actor" => true,
            "critic" => false,
            other => return Err(format!("SAC has no part {other:?} to poison (critic, actor)").into()),
        };
        Ok(SacState::poison(self, actor)?)
    }

    fn state_to_bytes(&self) -> Result<Vec<u8>, AlgoError> {
        Ok(self.to_bytes()?)
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), AlgoError> {
        let state = SacState::from_bytes(bytes)?;
        if state.config() != self.config() {
            return Err(format!("the SAC state's config differs from this run's: {:?} vs {:?}", state.config(), self.config()).into());
        }
        if state.hidden() != self.hidden() {
            return Err(format!("the SAC state's config differs from this run's: policy.hidden {} vs {}", state.hidden(), self.hidden()).into());
        }
        if state.dims() != self.dims() {
            return Err(format!("the SAC state's sizes differ from this run's: {:?} vs {:?}", state.dims(), self.dims()).into());
        }
        *self = state;
        Ok(())
    }

    fn extra_tensors(&self) -> (Vec<NamedTensor>, &'static str) {
        (crate::algo::nets::critic_tensors((0..2).map(|c| self.critic_flat(c))), "obs,z,i/k")
    }
}
