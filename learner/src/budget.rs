//! The schedule a budget implies, and the rule a schedule keeps to fit its budget.
//!
//! One piece of code for two users: the learner's config (`schedule.from_budget`, on by
//! default, fills in the fields below that a config leaves unset: `config::LearnerConfig`'s
//! `from_toml`) and the grid runner (`schedule_from_budget` in a grid file passes the same values
//! as `--set` overrides, `grid::plan::derive_schedule`). Both call [`derive`]. This module
//! imports nothing from the crate but the representation kinds; `config` imports it.
//!
//! # The schedule derived from a budget `T` (`run.total_env_steps`)
//! These are the rules of the learning benchmark the grid runner replaced. With `C` the cap on
//! stage 1's random steps (`schedule.max_random_steps` for the learner, 40000 for the grid,
//! which gives every method of a task the same random steps), and `P = clamp(T / 20, 500,
//! 10000)`:
//! - random steps before learning: `min(T / 3, C)` environment steps:
//!   `schedule.random_chunks` is that many divided by the method's chunk length ([`chunk_len`]:
//!   `acr.k` for `acr`, `chunks` and `dyne`, 1 for `identity` and the single-step `cvae`,
//!   `plas`, `laser`, `pgra` and `merlion`), at least 2 chunks. At
//!   `C` = 40000 and `k` = 4 this is the paper's 10^4 chunks of 4.
//! - ACR's pre-training (`run.representation = "acr"` only) `T_E` = `T_D` = `P`
//!   (`acr.pretrain_encoder_steps`, `acr.pretrain_decoder_steps`), and its range batch
//!   `acr.range_batch_size` = `clamp(T / 30, 1000, 10000)` chunks.
//! - DynE's pre-training (`run.representation = "dyne"` only): its official code's numbers
//!   (`[dyne]`'s defaults) scaled by the same `P / 10^4` as ACR's `T_E`:
//!   `dyne.vae_steps` = `3900 · P / 10^4`, `dyne.decoder_steps` = `P`, `dyne.marginal_batches`
//!   = `P / 10`, and its whitening batch `dyne.stat_samples` = `clamp(T / 30, 1000, 10000)`
//!   as ACR's range batch.
//! - The CVAE's pre-training (`run.representation = "cvae"` only): HyAR's 5000 steps scaled the
//!   same way, `cvae.pretrain_steps` = `5000 · P / 10^4`, and its residual's whitening batch
//!   `cvae.stat_samples` = `clamp(T / 30, 1000, 10000)`.
//! - PLAS's (`run.representation = "plas"` only): `plas.pretrain_steps` = `P`, as ACR's `T_E`
//!   (its official VAE trains offline for 500k steps, which has no online counterpart).
//!   LASER's, PGRA's and MERLION's likewise (each only with its own `run.representation`):
//!   `laser.pretrain_steps` = `P` with its whitening batch `laser.stat_samples` = `clamp(T / 30,
//!   1000, 10000)`, `pgra.pretrain_steps` = `P`, `merlion.pretrain_encoder_steps` =
//!   `merlion.pretrain_decoder_steps` = `P`, as ACR's `T_E` and `T_D`. The other
//!   representations pre-train nothing.
//! - evaluation period `schedule.eval_interval`: `clamp(T / 20, 1000, 5000)` environment steps.
//!
//! At `T ≥ 300k` (`T ≥ 200k` for all but the batches) these are the defaults, the paper's values
//! (10^4 chunks of 4, `T_E` = `T_D` = 10^4, a range batch of 10^4, `E` = 5000) and DynE's; the
//! task configs (5·10^5 and 10^6 steps) therefore leave them to the derivation. Thrower's `k` = 8
//! with the paper's 10^4 chunks takes `schedule.max_random_steps = 80000` in its config.
//!
//! # A schedule that fits its budget ([`check_fits`])
//! Stage 1's random steps (`schedule.random_chunks` × the chunk length) must leave stage 2 at
//! least one TD3 batch (`replay.batch_size`) of environment steps: `random_chunks · chunk length +
//! replay.batch_size ≤ run.total_env_steps`. A schedule that does not is refused when a run starts
//! or is checked (`learner --check`), naming the fields and by how much it is over. Pre-training,
//! the range batch and the evaluation period take no environment steps and have no such rule
//! (an evaluation period longer than stage 2 leaves the final evaluation only).

use crate::repr::RepresentationKind;

/// The paper's stage 1 at full scale: 10^4 random chunks of `k` = 4 steps; the grid's cap on
/// the random steps of every method, and `schedule.max_random_steps`'s default.
pub const PAPER_RANDOM_STEPS: u64 = 40_000;

/// The environment steps one chunk of `representation` takes: `acr.k` (`k`), but 1 for plain
/// TD3 on raw actions (`identity`) and the single-step representations (`cvae`, `plas`,
/// `laser`, `pgra`, `merlion`).
pub fn chunk_len(representation: RepresentationKind, k: usize) -> u64 {
    match representation {
        RepresentationKind::Identity
        | RepresentationKind::Cvae
        | RepresentationKind::Plas
        | RepresentationKind::Laser
        | RepresentationKind::Pgra
        | RepresentationKind::Merlion => 1,
        RepresentationKind::Acr | RepresentationKind::Chunks | RepresentationKind::Dyne => k.max(1) as u64,
    }
}

/// One derived field: its dotted name in the config and its value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Derived {
    pub key: &'static str,
    pub value: u64,
}

impl Derived {
    /// As a `--set` override: `key=value`.
    pub fn to_override(&self) -> String {
        format!("{}={}", self.key, self.value)
    }
}

/// The dotted names of every field [`derive`] may give a value, in its order.
pub const DERIVED_FIELDS: [&str; 17] = [
    "schedule.random_chunks",
    "schedule.eval_interval",
    "acr.pretrain_encoder_steps",
    "acr.pretrain_decoder_steps",
    "acr.range_batch_size",
    "dyne.vae_steps",
    "dyne.decoder_steps",
    "dyne.marginal_batches",
    "dyne.stat_samples",
    "cvae.pretrain_steps",
    "cvae.stat_samples",
    "plas.pretrain_steps",
    "laser.pretrain_steps",
    "laser.stat_samples",
    "pgra.pretrain_steps",
    "merlion.pretrain_encoder_steps",
    "merlion.pretrain_decoder_steps",
];

/// The schedule a budget of `total_env_steps` gives `representation` with chunks of `acr.k` =
/// `k` and a cap of `max_random_steps` random steps (see the module docs), in the order of
/// [`DERIVED_FIELDS`]: stage 1's random chunks and the evaluation period for every
/// representation, then the pre-training fields of the representation's own section.
pub fn derive(total_env_steps: u64, representation: RepresentationKind, k: usize, max_random_steps: u64) -> Vec<Derived> {
    let t = total_env_steps;
    let random_steps = (t / 3).min(max_random_steps);
    let mut out = vec![
        Derived { key: "schedule.random_chunks", value: (random_steps / chunk_len(representation, k)).max(2) },
        Derived { key: "schedule.eval_interval", value: (t / 20).clamp(1000, 5000) },
    ];
    let pretrain = (t / 20).clamp(500, 10_000);
    let big_batch = (t / 30).clamp(1000, 10_000);
    match representation {
        RepresentationKind::Acr => out.extend([
            Derived { key: "acr.pretrain_encoder_steps", value: pretrain },
            Derived { key: "acr.pretrain_decoder_steps", value: pretrain },
            Derived { key: "acr.range_batch_size", value: big_batch },
        ]),
        RepresentationKind::Dyne => out.extend([
            Derived { key: "dyne.vae_steps", value: pretrain * 3900 / 10_000 },
            Derived { key: "dyne.decoder_steps", value: pretrain },
            Derived { key: "dyne.marginal_batches", value: pretrain / 10 },
            Derived { key: "dyne.stat_samples", value: big_batch },
        ]),
        RepresentationKind::Cvae => out.extend([
            Derived { key: "cvae.pretrain_steps", value: pretrain * 5000 / 10_000 },
            Derived { key: "cvae.stat_samples", value: big_batch },
        ]),
        RepresentationKind::Plas => out.push(Derived { key: "plas.pretrain_steps", value: pretrain }),
        RepresentationKind::Laser => out.extend([
            Derived { key: "laser.pretrain_steps", value: pretrain },
            Derived { key: "laser.stat_samples", value: big_batch },
        ]),
        RepresentationKind::Pgra => out.push(Derived { key: "pgra.pretrain_steps", value: pretrain }),
        RepresentationKind::Merlion => out.extend([
            Derived { key: "merlion.pretrain_encoder_steps", value: pretrain },
            Derived { key: "merlion.pretrain_decoder_steps", value: pretrain },
        ]),
        RepresentationKind::Identity | RepresentationKind::Chunks => {}
    }
    out
}

/// What decides whether a schedule fits its budget ([`check_fits`]): the config's
/// `run.total_env_steps`, `run.representation`, `acr.k`, `schedule.random_chunks`,
/// `schedule.max_random_steps` and `replay.batch_size` (`LearnerConfig::budget_inputs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Inputs {
    pub total_env_steps: u64,
    pub representation: RepresentationKind,
    pub k: usize,
    pub random_chunks: u64,
    pub max_random_steps: u64,
    pub batch_size: usize,
}

impl Inputs {
    /// The environment steps stage 1's random chunks take at most: `schedule.random_chunks` ×
    /// the chunk length (a chunk cut short by an episode's end takes fewer).
    pub fn random_steps(&self) -> u64 {
        self.random_chunks.saturating_mul(chunk_len(self.representation, self.k))
    }
}

/// Checks that a schedule fits its budget (the module docs' rule): `Err` says which fields,
/// their values, and by how many environment steps they are over.
pub fn check_fits(cfg: &Inputs) -> Result<(), String> {
    let total = cfg.total_env_steps;
    let random = cfg.random_steps();
    let batch = cfg.batch_size as u64;
    let needed = random.saturating_add(batch);
    if needed <= total {
        return Ok(());
    }
    let chunked = matches!(cfg.representation, RepresentationKind::Acr | RepresentationKind::Chunks | RepresentationKind::Dyne);
    let chunk = if !chunked {
        format!("1 step (run.representation = \"{}\")", cfg.representation.as_str())
    } else {
        format!("acr.k = {}", cfg.k)
    };
    let derived = derive(total, cfg.representation, cfg.k, cfg.max_random_steps)[0].value;
    Err(format!(
        "the schedule does not fit run.total_env_steps = {total}: stage 1's random steps \
         (schedule.random_chunks = {} × {chunk} = {random}) and one TD3 batch of stage-2 steps \
         (replay.batch_size = {batch}) need {needed} environment steps, {} more than run.total_env_steps; \
         lower schedule.random_chunks (left unset, schedule.from_budget derives it from the budget: {derived}) \
         or raise run.total_env_steps",
        cfg.random_chunks,
        needed - total,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use RepresentationKind::{Acr, Chunks, Cvae, Dyne, Identity, Plas};

    fn values(t: u64, kind: RepresentationKind, k: usize) -> Vec<(&'static str, u64)> {
        derive(t, kind, k, PAPER_RANDOM_STEPS).into_iter().map(|d| (d.key, d.value)).collect()
    }

    #[test]
    fn at_the_task_configs_budgets_the_derivation_gives_the_papers_values() {
        for t in [300_000, 500_000, 1_000_000, 10_000_000] {
            assert_eq!(
                values(t, Acr, 4),
                [
                    ("schedule.random_chunks", 10_000),
                    ("schedule.eval_interval", 5000),
                    ("acr.pretrain_encoder_steps", 10_000),
                    ("acr.pretrain_decoder_steps", 10_000),
                    ("acr.range_batch_size", 10_000),
                ],
                "T = {t}"
            );
            // DynE's: the official code's (`[dyne]`'s defaults; the config's tests check those).
            assert_eq!(
                values(t, Dyne, 4)[2..],
                [("dyne.vae_steps", 3900), ("dyne.decoder_steps", 10_000), ("dyne.marginal_batches", 1000), ("dyne.stat_samples", 10_000)],
                "T = {t}"
            );
            // The CVAE's: HyAR's 5000 steps, and a whitening batch as ACR's range batch.
            assert_eq!(values(t, Cvae, 4)[2..], [("cvae.pretrain_steps", 5000), ("cvae.stat_samples", 10_000)], "T = {t}");
            assert_eq!(values(t, Plas, 4)[2..], [("plas.pretrain_steps", 10_000)], "T = {t}");
            // Thrower (k = 8): the paper's 10^4 chunks need a cap of 80000 random steps.
            assert_eq!(derive(t, Acr, 8, 80_000)[0], Derived { key: "schedule.random_chunks", value: 10_000 }, "T = {t}");
        }
    }

    #[test]
    fn the_quickstarts_old_budget_and_short_budgets_get_the_benchmarks_schedule() {
        // 60k: deploy/configs/quickstart.toml's stage 1 when its budget was 60k.
        assert_eq!(
            values(60_000, Acr, 4),
            [
                ("schedule.random_chunks", 5000),
                ("schedule.eval_interval", 3000),
                ("acr.pretrain_encoder_steps", 3000),
                ("acr.pretrain_decoder_steps", 3000),
                ("acr.range_batch_size", 2000),
            ]
        );
        // 3000 steps: 1000 random steps, the floors of the rest.
        assert_eq!(
            values(3000, Acr, 8),
            [
                ("schedule.random_chunks", 125),
                ("schedule.eval_interval", 1000),
                ("acr.pretrain_encoder_steps", 500),
                ("acr.pretrain_decoder_steps", 500),
                ("acr.range_batch_size", 1000),
            ]
        );
        assert_eq!(
            values(3000, Dyne, 4)[2..],
            [("dyne.vae_steps", 195), ("dyne.decoder_steps", 500), ("dyne.marginal_batches", 50), ("dyne.stat_samples", 1000)]
        );
    }

    #[test]
    fn every_method_gets_the_same_random_steps_and_only_its_own_pretraining() {
        assert_eq!(values(30_000, Identity, 4), [("schedule.random_chunks", 10_000), ("schedule.eval_interval", 1500)]);
        assert_eq!(values(30_000, Chunks, 4), [("schedule.random_chunks", 2500), ("schedule.eval_interval", 1500)]);
        assert_eq!(values(30_000, Acr, 8)[0], ("schedule.random_chunks", 1250));
        assert_eq!(values(30_000, Dyne, 8)[0], ("schedule.random_chunks", 1250));
        // Tiny budgets keep at least two chunks and the floors.
        let tiny = values(10, Acr, 4);
        assert_eq!(tiny[..3], [("schedule.random_chunks", 2), ("schedule.eval_interval", 1000), ("acr.pretrain_encoder_steps", 500)]);
        // Every derived key is one `apply` knows, in DERIVED_FIELDS' order.
        for kind in [Acr, Identity, Chunks, Dyne, Cvae, Plas] {
            let keys: Vec<&str> = derive(1000, kind, 4, 100).iter().map(|d| d.key).collect();
            let order: Vec<&str> = DERIVED_FIELDS.iter().copied().filter(|k| keys.contains(k)).collect();
            assert_eq!(keys, order);
        }
    }

    /// Thrower's `k` = 8 and batch 100 at budget `t`, the schedule `derive` gives unless set.
    fn inputs(t: u64, representation: RepresentationKind, random_chunks: Option<u64>) -> Inputs {
        let derived = derive(t, representation, 8, PAPER_RANDOM_STEPS)[0].value;
        Inputs {
            total_env_steps: t,
            representation,
            k: 8,
            random_chunks: random_chunks.unwrap_or(derived),
            max_random_steps: PAPER_RANDOM_STEPS,
            batch_size: 100,
        }
    }

    #[test]
    fn a_schedule_fits_when_its_random_steps_leave_one_batch_to_stage_2() {
        // 100 chunks of 8 + a batch of 100 = 900 steps.
        assert_eq!(check_fits(&inputs(900, Acr, Some(100))), Ok(()));
        let err = check_fits(&inputs(899, Acr, Some(100))).unwrap_err();
        assert!(err.contains("schedule.random_chunks = 100 × acr.k = 8 = 800"), "{err}");
        assert!(err.contains("replay.batch_size = 100") && err.contains("need 900 environment steps, 1 more than run.total_env_steps"), "{err}");
        assert!(err.contains("run.total_env_steps = 899") && err.contains("derives it from the budget: 37"), "{err}");
        // Plain TD3's chunks are single steps.
        let err = check_fits(&inputs(3000, Identity, Some(2950))).unwrap_err();
        assert!(err.contains("2950 × 1 step (run.representation = \"identity\") = 2950") && err.contains("50 more"), "{err}");
        let err = check_fits(&inputs(3000, Cvae, Some(2950))).unwrap_err();
        assert!(err.contains("2950 × 1 step (run.representation = \"cvae\") = 2950"), "{err}");
        // What the derivation gives always fits from a few hundred steps up.
        for t in [400, 1000, 3000, 10_000, 100_000, 1_000_000] {
            for kind in [Acr, Identity, Chunks, Dyne, Cvae] {
                assert_eq!(check_fits(&inputs(t, kind, None)), Ok(()), "T = {t}, {kind:?}");
            }
        }
    }
}
