//! A run's policy out of its checkpoint (`learner export`, `learner eval`): the weights
//! snapshot the actors act with, as the safetensors file of [`protocol::policy_file`], with the
//! encoder (and, when asked, the critics) carried along.
//!
//! The networks are rebuilt from the checkpoint's own resolved config and loaded from its
//! states; the replay buffers are read (they are in the same file) but never allocated anew.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use protocol::exit::BadInput;
use protocol::policy_file::PolicyFile;

use super::checkpoint::{Checkpoint, CheckpointDir};
use super::trainer::{build_algorithm, env_dims, snapshot_values};
use crate::config::LearnerConfig;
use crate::repr;

/// The checkpoint `learner export` and `learner eval` read: `checkpoint` when given, else the
/// newest one of `run_dir/checkpoints/` that reads back whole.
pub fn find_checkpoint(run_dir: &Path, checkpoint: Option<&Path>) -> anyhow::Result<(PathBuf, Checkpoint)> {
    if let Some(path) = checkpoint {
        let c = Checkpoint::read(path)
            .with_context(|| format!("cannot read the checkpoint {}", path.display()))
            .map_err(|e| anyhow::Error::new(BadInput::of(e)))?;
        return Ok((path.to_path_buf(), c));
    }
    if !run_dir.is_dir() {
        bail!(BadInput::new(format!("no run folder at {}", run_dir.display())));
    }
    if !["config.toml", "metrics.jsonl", "checkpoints"].iter().any(|f| run_dir.join(f).exists()) {
        bail!(BadInput::new(format!(
            "{} is not a run folder (it has no config.toml, metrics.jsonl or checkpoints/): pass the folder a run wrote, runs/<run.name> by default, or a checkpoint file with --checkpoint",
            run_dir.display()
        )));
    }
    let dir = CheckpointDir::new(run_dir, 1);
    let outcome = dir
        .load_latest()
        .with_context(|| format!("cannot list the checkpoints in {}", dir.path().display()))?;
    match outcome.found {
        Some(found) => Ok(found),
        None if outcome.refused.is_empty() => {
            bail!(BadInput::new(format!(
                "the run in {} has no checkpoint yet: a run writes one when stage 1's collection ends, every checkpoint.interval_updates updates and at its end",
                run_dir.display()
            )))
        }
        None => bail!(BadInput::new(format!(
            "no checkpoint of the run in {} reads back whole; the newest refusal: {}",
            run_dir.display(),
            outcome.refused[0]
        ))),
    }
}

/// The policy of `checkpoint` (found by [`find_checkpoint`]) as a [`PolicyFile`]; with
/// `critics`, both critics go along as `critic1.{i}.weight`, … (input `(s, z, i/k)`, the
/// snapshot's weight convention).
pub fn policy_of(path: &Path, checkpoint: &Checkpoint, critics: bool) -> anyhow::Result<PolicyFile> {
    let m = &checkpoint.meta;
    if !m.stage1_done {
        bail!(BadInput::new(format!(
            "the checkpoint {} was written during stage 1 (at {} env steps): there is no trained policy in it yet",
            path.display(),
            m.env_steps
        )));
    }
    let cfg = LearnerConfig::from_toml(&checkpoint.config, &[], path)
        .with_context(|| format!("the config stored in {}", path.display()))?;
    let env = cfg.env_spec().context("the checkpoint's task")?;
    let kind = cfg.run.representation;
    let mut repr = repr::build(kind, &cfg.repr_sections(), env_dims(&env), 0)
        .with_context(|| format!("cannot build the {} representation", kind.label()))?;
    let repr_bytes = checkpoint.repr.as_deref().context("the checkpoint has no representation state after stage 1")?;
    repr.load_state(repr_bytes).context("the checkpoint's representation state")?;
    let algo_bytes = checkpoint.algorithm.as_deref().context("the checkpoint has no algorithm state after stage 1")?;
    let mut algo = build_algorithm(&cfg, &env, repr.latent_dim(), repr.k(), repr.range().b)?;
    algo.load_state(algo_bytes)
        .map_err(|e| anyhow::anyhow!("the checkpoint's {} state: {e}", cfg.run.algorithm.label()))?;
    let layout = repr.snapshot_layout(&algo.policy_layout());
    let values = snapshot_values(repr.as_ref(), algo.as_ref(), &layout)?;

    let mut meta = BTreeMap::new();
    let file_name = path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
    for (key, value) in [
        ("task", m.env.clone()),
        ("representation", m.representation.clone()),
        ("algorithm", cfg.run.algorithm.as_str().to_string()),
        ("run_name", cfg.run.name.clone()),
        ("checkpoint", file_name),
        ("checkpoint_seq", m.seq.to_string()),
        ("env_steps", m.env_steps.to_string()),
        ("updates", m.updates.to_string()),
        ("weights_version", m.weights_version.to_string()),
        ("representation_version", m.representation_version.to_string()),
        ("run_complete", m.complete.to_string()),
        ("learner_version", env!("CARGO_PKG_VERSION").to_string()),
        ("config", checkpoint.config.clone()),
    ] {
        meta.insert(key.to_string(), value);
    }
    let mut extra = repr.extra_tensors();
    if critics {
        let (tensors, input) = algo.extra_tensors();
        meta.insert("critic_input".to_string(), input.to_string());
        extra.extend(tensors);
    }
    Ok(PolicyFile { layout, values, meta, extra })
}

/// Writes `policy` to `out` whole (a temporary beside it, then a rename).
pub fn write_policy(policy: &PolicyFile, out: &Path) -> anyhow::Result<u64> {
    let bytes = policy.to_bytes(&out.display().to_string())?;
    crate::files::write_atomically(out, &bytes).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(bytes.len() as u64)
}
