//! The RL algorithms that train the latent policy: one interface, [`Algorithm`], with TD3
//! ([`td3`]), DDPG ([`ddpg`]) and SAC ([`sac`]) behind it, on the shared networks (`nets`:
//! the flat MLP, the actor's layout and the stacked critics' passes; `nets_burn`: their burn
//! form for the reference updates). It mirrors [`crate::repr::Representation`]: the trainer holds a
//! `Box<dyn Algorithm>` that [`build`] made from `run.algorithm`, and never names the kind.
//!
//! What the trainer asks of an algorithm: one update on a batch of `(chunk, i)` samples of
//! `D` (reported as named [`Scalar`]s and which of its steps went through or were refused,
//! for the divergence guard); the policy section of the weights snapshot; the range hook (the
//! adaptive constraint moved `b`); the whole state to and from bytes (checkpoints); where a
//! non-finite parameter sits; and, for `learner export`, its networks beyond the policy.
//!
//! Pure: no IPC, no files, no clocks (as [`crate::repr`]).
//!
//! # Adding an algorithm
//! A module under `algo/` with its config section (a struct that implements [`Section`]:
//! validation with [`crate::checks`], the acting noise, the builder) and an `impl Algorithm`
//! for its state; then the registration lines: a variant of [`AlgorithmKind`] (with its
//! spellings), its [`SCALARS`](td3::seam::SCALARS) in [`scalars`], and in `crate::config` the
//! section's field and its arm of `LearnerConfig::algorithm_section`.

pub mod ddpg;
mod nets;
mod nets_burn;
pub mod sac;
pub mod td3;

use protocol::policy_file::NamedTensor;
use protocol::snapshot::PolicyLayout;
use serde::{Deserialize, Serialize};

use crate::batch::TransitionBatch;
use crate::checks::RangeError;
pub use crate::scalars::Scalar;

/// Which algorithm trains the policy (`run.algorithm`); orthogonal to `run.representation`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlgorithmKind {
    /// TD3 (Fujimoto et al., 2018) in the representation's latent space, `[td3]`.
    Td3,
    /// DDPG (Lillicrap et al., 2016) as the TD3 repository's `OurDDPG`, `[ddpg]`.
    Ddpg,
    /// SAC (Haarnoja et al., 2018) with a learned temperature, `[sac]`.
    Sac,
}

impl AlgorithmKind {
    /// The config's spelling, for logs and checkpoints.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Td3 => "td3",
            Self::Ddpg => "ddpg",
            Self::Sac => "sac",
        }
    }

    /// What [`build`]'s errors call it.
    pub fn label(self) -> &'static str {
        match self {
            Self::Td3 => "TD3",
            Self::Ddpg => "DDPG",
            Self::Sac => "SAC",
        }
    }
}

/// The sizes an algorithm's networks are built for: the policy maps `obs_dim → latent_dim`;
/// the critics take `(s, z, i/k)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PolicyDims {
    pub obs_dim: usize,
    pub latent_dim: usize,
    /// Chunk length (1 on raw actions).
    pub k: usize,
}

impl PolicyDims {
    /// Critic input width: state, latent, and the in-chunk step.
    pub fn critic_in(&self) -> usize {
        self.obs_dim + self.latent_dim + 1
    }
}

/// An algorithm's error, for the caller to wrap with its context.
pub type AlgoError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A step of an update the divergence guard refused (its loss or gradient was not finite, so it
/// was not applied): the part it belongs to, as the guard counts streaks of it (`critic
/// steps`), and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Refusal {
    pub part: &'static str,
    pub why: String,
}

/// What one update did. [`Algorithm::update`] clears and refills it, so a caller that keeps one
/// allocates nothing per update.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UpdateReport {
    /// The named values of the steps that were applied (`losses/qf_loss`, …).
    pub scalars: Vec<Scalar>,
    /// The parts whose steps were applied, by the guard's names (`critic steps`, `actor
    /// steps`). Empty when nothing was applied: then the update does not count.
    pub applied: Vec<&'static str>,
    /// The step that was refused, if any.
    pub refused: Option<Refusal>,
}

impl UpdateReport {
    /// Starts a report over.
    pub fn clear(&mut self) {
        self.scalars.clear();
        self.applied.clear();
        self.refused = None;
    }

    /// Whether anything of the update was applied (so that it counts as an update).
    pub fn counts(&self) -> bool {
        !self.applied.is_empty()
    }
}

/// The swappable RL algorithm (see the module docs).
pub trait Algorithm {
    /// A short name for logs and checkpoints (`td3`).
    fn name(&self) -> &'static str;

    /// Updates applied so far.
    fn n_updates(&self) -> u64;

    /// The adaptive constraint moved the range to `b` (appendix A.1).
    fn set_range(&mut self, b: f32) -> Result<(), AlgoError>;

    /// One update on `batch`, reported into `report` (cleared first). The batch is the
    /// algorithm's to use as scratch (TD3's `actor_states = "every_step"` writes `s_{t+i}`
    /// over `s_t`).
    fn update(&mut self, batch: &mut TransitionBatch, report: &mut UpdateReport) -> Result<(), AlgoError>;

    /// The discount `γ` its targets use, which the replay's sampled `k`-step returns are
    /// discounted with too (TD3: `td3.gamma`).
    fn discount(&self) -> f32;

    /// The latent policy's architecture in the snapshot: its head and hidden layers (TD3: a
    /// deterministic `b·tanh` head over two ReLU layers of `policy.hidden`).
    fn policy_layout(&self) -> PolicyLayout;

    /// Writes the policy's parameters into the snapshot's policy section (`out`, laid out as
    /// [`protocol::snapshot`] says for the layout's policy).
    fn export_policy(&self, out: &mut [f32]) -> Result<(), AlgoError>;

    /// The first network that holds a NaN or an infinity, by name; `None` when all are
    /// finite. The trainer checks it before a checkpoint.
    fn non_finite_part(&self) -> Option<&'static str>;

    /// Fault injection for the divergence guard's end-to-end test: one parameter of `part`
    /// (`critic` or `actor`) becomes NaN.
    fn poison(&mut self, part: &str) -> Result<(), AlgoError>;

    /// The whole training state as bytes (a [`crate::frame`]: versioned and checksummed).
    fn state_to_bytes(&self) -> Result<Vec<u8>, AlgoError>;

    /// Restores a state written by [`Algorithm::state_to_bytes`] of an algorithm built with
    /// the same config and sizes; a damaged, foreign or mismatched state is an error and
    /// changes nothing.
    fn load_state(&mut self, bytes: &[u8]) -> Result<(), AlgoError>;

    /// The networks beyond the policy (TD3: both critics), as named tensors for `learner
    /// export --critics`, and what their input is (`obs,z,i/k`).
    fn extra_tensors(&self) -> (Vec<NamedTensor>, &'static str);
}

/// An algorithm's config section (`[td3]`, …): what the learner asks of it before any
/// network exists.
pub trait Section {
    /// Checks every field's range; errors name the field as `<section>.<field>`.
    fn validate(&self) -> Result<(), RangeError>;

    /// The Gaussian exploration noise the actors add to the policy's output at acting time,
    /// and its unit (TD3: `td3.exploration_noise` in `td3.noise_unit`).
    fn acting_noise(&self) -> (f32, protocol::snapshot::NoiseUnit);

    /// The algorithm, with networks for `dims` whose hidden layers are `hidden` wide
    /// (`policy.hidden`, every algorithm's), the range `b` and `seed`.
    fn build(&self, hidden: usize, dims: PolicyDims, b: f32, seed: u64) -> Result<Box<dyn Algorithm + Send>, AlgoError>;
}

/// Every algorithm's named scalars with their meanings, for the metrics table (`docs/metrics.md`)
/// and its checks: the trainer and the metrics name no algorithm. A name two algorithms share
/// (one name per quantity) is listed once, its meanings joined.
pub fn scalars() -> Vec<(&'static str, String)> {
    let mut out: Vec<(&'static str, String)> = Vec::new();
    for (name, meaning) in td3::seam::SCALARS.iter().chain(&ddpg::SCALARS).chain(&sac::seam::SCALARS) {
        match out.iter_mut().find(|(n, _)| n == name) {
            Some((_, m)) => {
                m.push_str("; ");
                m.push_str(meaning);
            }
            None => out.push((name, meaning.to_string())),
        }
    }
    out
}

/// Builds the algorithm a section describes (as [`Section::build`]).
pub fn build(
    section: &dyn Section,
    hidden: usize,
    dims: PolicyDims,
    b: f32,
    seed: u64,
) -> Result<Box<dyn Algorithm + Send>, AlgoError> {
    section.build(hidden, dims, b, seed)
}
