//! The learner-free check mode: run N episodes of a fixed policy (zero, random, or a policy file
//! of `learner export`) on one env and summarise them.
//!
//! Seeding, as a gymnasium loop does it: the first `reset` gets the seed, later resets continue
//! the env's RNG. The random policy draws from its own ChaCha8 stream, seeded from the same seed
//! with a fixed offset so that it is independent of the env's stream. Everything but
//! `env_steps_per_second` is therefore a pure function of (env, policy, episodes, seed).
//!
//! # Deviations and decisions
//! - Returns are summed in `f64` from the `f32` step rewards; `std_return` is the population
//!   standard deviation (numpy's default, ddof 0).
//! - `env_steps_per_second` counts every `step` call over the wall time of the whole run, resets
//!   included.

use std::str::FromStr;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use protocol::policy_file::PolicyFile;
use protocol::snapshot::SnapshotError;

use crate::actor::inference::BatchedPolicy;
use crate::envs::{self, Env, EnvError};

/// Added to the seed for the random policy's stream, so the policy and the env never share one.
pub const POLICY_SEED_OFFSET: u64 = 0x9E37_79B9_7F4A_7C15;

/// The fixed policies of the check mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RolloutPolicy {
    /// The all-zero action.
    Zero,
    /// Uniform over the action box `[act_low, act_high]`.
    Random,
}

impl RolloutPolicy {
    pub fn name(self) -> &'static str {
        match self {
            RolloutPolicy::Zero => "zero",
            RolloutPolicy::Random => "random",
        }
    }
}

impl FromStr for RolloutPolicy {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "zero" => Ok(RolloutPolicy::Zero),
            "random" => Ok(RolloutPolicy::Random),
            other => Err(format!(
                "unknown rollout policy '{other}': expected zero or random"
            )),
        }
    }
}

/// The one JSON line the check mode prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RolloutReport {
    pub env: String,
    /// `zero`, `random`, or `file` (a policy exported by `learner export`).
    pub policy: String,
    pub episodes: u32,
    pub seed: u64,
    pub mean_return: f64,
    pub std_return: f64,
    pub mean_episode_length: f64,
    pub env_steps_per_second: f64,
    /// Every episode's return, in order (for checking determinism bit for bit).
    pub returns: Vec<f64>,
    /// Every episode's length in env steps, in order.
    pub lengths: Vec<u32>,
}

/// Runs `episodes` episodes of `policy` on a fresh `env_name`, seeded with `seed`.
pub fn run_rollout(
    env_name: &str,
    policy: RolloutPolicy,
    episodes: u32,
    seed: u64,
) -> Result<RolloutReport, RolloutError> {
    let mut env = envs::make(env_name)?;
    let spec = env.spec().clone();
    let mut policy_rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(POLICY_SEED_OFFSET));
    let act = |_obs: &[f32], action: &mut [f32]| {
        match policy {
            RolloutPolicy::Zero => action.fill(0.0),
            RolloutPolicy::Random => {
                for (a, (&low, &high)) in action.iter_mut().zip(spec.act_low.iter().zip(&spec.act_high)) {
                    *a = policy_rng.random_range(low..=high);
                }
            }
        }
        Ok::<(), EnvError>(())
    };
    episodes_of(env.as_mut(), 1, act, policy.name(), episodes, seed, None)
}

/// What `actor --policy FILE --record OUT` writes (JSON): the task's model and, per evaluation
/// episode, the simulation's state after the reset and after every env step, so that `python
/// -m acr_actor render` can draw the episodes with MuJoCo's renderer.
#[derive(Debug, Clone, Serialize)]
pub struct Recording {
    pub env: String,
    /// The MJCF text the env compiles ([`envs::model_xml`]).
    pub model_xml: String,
    /// Simulated seconds per env step (`timestep × frame_skip`): one frame each.
    pub step_seconds: f64,
    pub nq: usize,
    /// Mocap bodies (the reachers' targets); their positions are in the frames too.
    pub nmocap: usize,
    pub episodes: Vec<RecordedEpisode>,
}

/// One recorded episode: `qpos[f]` and `mocap_pos[f]` (flattened, `nmocap × 3`) of frame `f`.
#[derive(Debug, Clone, Serialize)]
pub struct RecordedEpisode {
    pub episode_return: f64,
    pub qpos: Vec<Vec<f64>>,
    pub mocap_pos: Vec<Vec<f64>>,
}

impl Recording {
    fn new(env_name: &str, env: &dyn Env) -> Result<Self, EnvError> {
        let sim = env.sim();
        Ok(Self {
            env: env_name.to_string(),
            model_xml: envs::model_xml(env_name)?,
            step_seconds: sim.step_seconds(),
            nq: sim.qpos().len(),
            nmocap: sim.mocap_pos_flat().len() / 3,
            episodes: Vec::new(),
        })
    }

    fn frame(&mut self, env: &dyn Env) {
        let sim = env.sim();
        if let Some(e) = self.episodes.last_mut() {
            e.qpos.push(sim.qpos().to_vec());
            e.mocap_pos.push(sim.mocap_pos_flat());
        }
    }
}

/// Runs `episodes` episodes of the deterministic policy in `file` (`learner export`'s) on a
/// fresh `env_name`, seeded with `seed` as [`run_rollout`] does: at each chunk boundary
/// `z = b·tanh(π(s))`, `c = D(μ + σ ⊙ z)` (no exploration noise), and the chunk's `k` actions
/// run open-loop (an episode that ends inside a chunk drops the rest of it). This is what an
/// actor does in the Evaluate phase, with [`BatchedPolicy`], one env.
pub fn run_policy_file(env_name: &str, file: &PolicyFile, episodes: u32, seed: u64) -> anyhow::Result<RolloutReport> {
    Ok(record_policy_file(env_name, file, episodes, seed, false)?.0)
}

/// [`run_policy_file`], and with `record` the episodes' states as a [`Recording`].
pub fn record_policy_file(
    env_name: &str,
    file: &PolicyFile,
    episodes: u32,
    seed: u64,
    record: bool,
) -> anyhow::Result<(RolloutReport, Option<Recording>)> {
    let mut env = envs::make(env_name)?;
    let spec = env.spec().clone();
    let layout = &file.layout;
    if (layout.obs_dim, layout.act_dim) != (spec.obs_dim, spec.act_dim) {
        anyhow::bail!(
            "the policy was exported for obs_dim {} and act_dim {}, but {} has {} and {}",
            layout.obs_dim,
            layout.act_dim,
            spec.name,
            spec.obs_dim,
            spec.act_dim
        );
    }
    let mut policy = BatchedPolicy::new(layout, 1)?;
    let k = layout.k;
    let values = &file.values;
    let act = |obs: &[f32], chunk: &mut [f32]| -> Result<(), SnapshotError> {
        policy.obs_row_mut(0).copy_from_slice(obs);
        policy.policy(values, 0, 1)?;
        policy.decode(values, 0, 1)?;
        chunk.copy_from_slice(policy.chunk_row(0));
        Ok(())
    };
    let mut recording = if record { Some(Recording::new(env_name, env.as_ref())?) } else { None };
    let report = episodes_of(env.as_mut(), k, act, "file", episodes, seed, recording.as_mut())?;
    Ok((report, recording))
}

/// What can stop a rollout: the env, or the policy's forward.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Policy(#[from] SnapshotError),
}

/// The episode loop of the check mode: `act(obs, chunk)` fills a chunk of `k` actions at
/// every chunk boundary; the first reset gets `seed`, later ones continue the env's RNG.
fn episodes_of<E>(
    env: &mut dyn Env,
    k: usize,
    mut act: impl FnMut(&[f32], &mut [f32]) -> Result<(), E>,
    policy: &str,
    episodes: u32,
    seed: u64,
    mut recording: Option<&mut Recording>,
) -> Result<RolloutReport, RolloutError>
where
    RolloutError: From<E>,
{
    let spec = env.spec().clone();
    let mut chunk = vec![0.0f32; k * spec.act_dim];
    let mut returns = Vec::with_capacity(episodes as usize);
    let mut lengths = Vec::with_capacity(episodes as usize);
    let mut total_steps: u64 = 0;

    let start = Instant::now();
    for episode in 0..episodes {
        env.reset(if episode == 0 { Some(seed) } else { None });
        if let Some(r) = recording.as_deref_mut() {
            r.episodes.push(RecordedEpisode { episode_return: 0.0, qpos: Vec::new(), mocap_pos: Vec::new() });
            r.frame(env);
        }
        let mut episode_return = 0.0f64;
        let mut length = 0u32;
        'episode: loop {
            act(env.obs(), &mut chunk)?;
            for action in chunk.chunks_exact(spec.act_dim) {
                let step = env.step(action)?;
                episode_return += step.reward as f64;
                length += 1;
                let done = step.terminated || step.truncated;
                if let Some(r) = recording.as_deref_mut() {
                    r.frame(env);
                }
                if done {
                    break 'episode;
                }
            }
        }
        total_steps += length as u64;
        if let Some(e) = recording.as_deref_mut().and_then(|r| r.episodes.last_mut()) {
            e.episode_return = episode_return;
        }
        returns.push(episode_return);
        lengths.push(length);
    }
    let elapsed = start.elapsed().as_secs_f64();

    let (mean_return, std_return) = mean_std(&returns);
    let lengths_f: Vec<f64> = lengths.iter().map(|&l| l as f64).collect();
    let (mean_episode_length, _) = mean_std(&lengths_f);
    Ok(RolloutReport {
        env: spec.name,
        policy: policy.to_string(),
        episodes,
        seed,
        mean_return,
        std_return,
        mean_episode_length,
        env_steps_per_second: if elapsed > 0.0 {
            total_steps as f64 / elapsed
        } else {
            0.0
        },
        returns,
        lengths,
    })
}

/// Mean and population standard deviation; (0, 0) for an empty slice.
fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}
