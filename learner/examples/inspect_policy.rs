//! Diagnostic: where does a trained run's policy act, and what do its chunks do?
//!
//! Loads the newest checkpoint of a run folder (its TD3 state and representation), runs
//! evaluation episodes in-process on a real env exactly as an actor evaluates (no noise, each
//! chunk decoded once and executed open-loop), and prints one JSON line with:
//! - `return`: mean evaluation return, and `action_sq`: mean `Σa²` per environment step of the
//!   executed actions (on the reachers the reward is `−dist − Σa²`, so `dist` is given too);
//! - `z_abs_over_b`: mean `|z| / b` of the policy's latents, `z_edge`: the fraction of latent
//!   coordinates beyond `0.9 b` (how often the policy sits at its box's edge);
//! - `inverse_rms`: RMS of `E(D(μ + σz)) − z` in standardised coordinates over the policy's own
//!   `z` (every representation whose encoder reads the chunk and the state alone; not the
//!   identity, not PGRA): whether the policy acts where the decoder is an inverse of the
//!   encoder (inside the encoder's image) or outside it; `z_rms` for scale.
//!
//! `cargo run --release -p learner --example inspect_policy`, environment variables `RUN` (a run
//! folder holding `checkpoints/`), `EPISODES` (10), `SEED` (12345: the episodes' resets).
use learner::config::{LearnerConfig, RepresentationKind};
use learner::repr::{EnvDims, ReprError, Representation};
use learner::service::checkpoint::{CheckpointDir, LoadOutcome};
use learner::td3::Td3State;
use std::path::PathBuf;

fn var(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

fn main() -> anyhow::Result<()> {
    let run = PathBuf::from(var("RUN", "runs/quickstart"));
    let episodes: usize = var("EPISODES", "10").parse()?;
    let seed: u64 = var("SEED", "12345").parse()?;

    let LoadOutcome { found, .. } = CheckpointDir::new(&run, 3).load_latest()?;
    let (_, checkpoint) = found.ok_or_else(|| anyhow::anyhow!("{}: no readable checkpoint", run.display()))?;
    let cfg = LearnerConfig::from_toml(&checkpoint.config, &[], &run.join("checkpoint config"))?;
    let mut env = actors::envs::make(&cfg.run.env)?;
    let spec = env.spec().clone();
    let dims = EnvDims { obs_dim: spec.obs_dim, act_dim: spec.act_dim, act_low: spec.act_low.clone(), act_high: spec.act_high.clone() };
    let mut repr: Box<dyn Representation> = learner::repr::build(cfg.run.representation, &cfg.repr_sections(), dims, 0)?;
    if let Some(bytes) = &checkpoint.repr {
        repr.load_state(bytes)?;
    }
    let td3 = Td3State::from_bytes(checkpoint.algorithm.as_deref().ok_or_else(|| anyhow::anyhow!("the checkpoint holds no algorithm state"))?)?;
    let (k, act_dim, ld) = (repr.k(), spec.act_dim, repr.latent_dim());
    let range = repr.range().clone();
    // The identity's inverse is exact; PGRA's encoder needs the next state (refused by name).
    let mut measure_inverse = cfg.run.representation != RepresentationKind::Identity;

    let (mut returns, mut action_sq, mut steps) = (Vec::new(), 0.0f64, 0usize);
    let (mut z_abs, mut z_edge, mut z_n) = (0.0f64, 0usize, 0usize);
    let (mut inv_sq, mut z_sq, mut inv_n) = (0.0f64, 0.0f64, 0usize);
    for e in 0..episodes {
        let mut obs = env.reset(Some(seed + e as u64)).to_vec();
        let mut ret = 0.0f64;
        'episode: loop {
            let z = td3.policy(&obs, 1);
            for &v in &z {
                z_abs += (v.abs() / range.b) as f64;
                z_edge += usize::from(v.abs() > 0.9 * range.b);
                z_n += 1;
            }
            let latent = range.latent_from_z(&z);
            let chunk = repr.decode(&obs, &latent, 1)?;
            if measure_inverse {
                match repr.encode(&obs, &chunk, 1) {
                    Ok(mut again) => {
                        range.standardise(&mut again);
                        for (a, b) in again.iter().zip(&z) {
                            inv_sq += ((a - b) as f64).powi(2);
                            z_sq += (*b as f64).powi(2);
                            inv_n += 1;
                        }
                    }
                    Err(ReprError::NeedsNextState { .. }) => measure_inverse = false,
                    Err(e) => return Err(e.into()),
                }
            }
            for i in 0..k {
                let a: Vec<f32> = chunk[i * act_dim..(i + 1) * act_dim]
                    .iter()
                    .enumerate()
                    .map(|(j, v)| v.clamp(spec.act_low[j], spec.act_high[j]))
                    .collect();
                action_sq += a.iter().map(|v| (v * v) as f64).sum::<f64>();
                steps += 1;
                let s = env.step(&a)?;
                ret += s.reward as f64;
                let done = s.terminated || s.truncated;
                obs = s.obs.to_vec();
                if done {
                    break 'episode;
                }
            }
        }
        returns.push(ret);
    }
    let mean_return = returns.iter().sum::<f64>() / returns.len() as f64;
    let action_sq = action_sq / steps as f64;
    let reacher = cfg.run.env.starts_with("reacher");
    let dist = reacher.then(|| -mean_return / (steps as f64 / episodes as f64) - action_sq);
    let json = serde_json::json!({
        "probe": "policy",
        "run": run.display().to_string(),
        "env": cfg.run.env,
        "representation": format!("{:?}", cfg.run.representation),
        "env_steps": checkpoint.meta.env_steps,
        "episodes": episodes,
        "return": mean_return,
        "action_sq": action_sq,
        "dist": dist,
        "b": range.b,
        "latent_dim": ld,
        "z_abs_over_b": z_abs / z_n as f64,
        "z_edge": z_edge as f64 / z_n as f64,
        "inverse_rms": (inv_n > 0).then(|| (inv_sq / inv_n as f64).sqrt()),
        "z_rms": (inv_n > 0).then(|| (z_sq / inv_n as f64).sqrt()),
    });
    println!("{json}");
    Ok(())
}
