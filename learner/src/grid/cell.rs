//! One cell's folder: what state it is in, its evaluation curve, the runner's record of its
//! launches, and the lock that keeps two processes from running it at once.
//!
//! # States
//! The learner writes `config.toml` and `metrics.jsonl` when a run starts, checkpoints while it
//! runs, and `summary.json` as the very last thing (also when it is stopped by a signal, then
//! with `"stopped_early": true`). So a cell is
//! - **done** when `summary.json` says it was not stopped early and reached the budget;
//! - **not started** when its folder holds no `metrics.jsonl` (the learner refuses to start a
//!   new run over one, and `--resume` refuses a folder without one);
//! - **interrupted** otherwise: stopped, killed, or its budget raised since. `learner --resume`
//!   continues it from its newest usable checkpoint, or starts it over in the same folder when
//!   it has none yet (killed before the end of stage 1's collection).
//!
//! A learner killed after its final checkpoint (marked complete) but before `summary.json` is
//! interrupted by these rules, yet `--resume` refuses it as finished. [`finish_from_checkpoint`]
//! handles that case: it verifies the checkpoint whole and writes `summary.json` from it.
//!
//! # The lock
//! `<cell>/.lock`, held with `flock` by the process that runs the cell and inherited by its
//! learner (and so by the learner's actors): the lock is free only once every process of the
//! cell is gone, even when the runner itself was killed and its learner is still shutting down.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// What a cell folder holds, as far as running it goes.
#[derive(Debug, Clone, PartialEq)]
pub enum CellState {
    NotStarted,
    /// Finished: `summary.json` reached the budget and was not stopped early.
    Done,
    /// Started and not finished; `why` says what was found, `env_steps` how far it got.
    Interrupted { why: String, env_steps: u64 },
}

impl CellState {
    pub fn word(&self) -> &'static str {
        match self {
            CellState::NotStarted => "not started",
            CellState::Done => "done",
            CellState::Interrupted { .. } => "interrupted",
        }
    }
}

/// The state of the cell in `dir` whose budget is `budget` (see the module docs).
pub fn state(dir: &Path, budget: u64) -> CellState {
    let metrics = dir.join("metrics.jsonl");
    if !metrics.is_file() {
        return CellState::NotStarted;
    }
    let env_steps = || last_env_steps(&metrics);
    let summary = match std::fs::read_to_string(dir.join("summary.json")) {
        Ok(text) => text,
        Err(_) => return CellState::Interrupted { why: "no summary.json".into(), env_steps: env_steps() },
    };
    let summary: Value = match serde_json::from_str(&summary) {
        Ok(v) => v,
        Err(_) => return CellState::Interrupted { why: "summary.json is not JSON".into(), env_steps: env_steps() },
    };
    let steps = summary["env_steps"].as_u64().unwrap_or(0);
    if summary["stopped_early"].as_bool() != Some(false) {
        CellState::Interrupted { why: "stopped early".into(), env_steps: steps }
    } else if steps < budget {
        CellState::Interrupted { why: format!("finished at {steps} steps, the budget is now {budget}"), env_steps: steps }
    } else {
        CellState::Done
    }
}

/// `env_steps` of the last readable line of a metrics file (0 if none).
fn last_env_steps(metrics: &Path) -> u64 {
    read_metrics(metrics).ok().and_then(|lines| lines.last().and_then(|l| l["env_steps"].as_u64())).unwrap_or(0)
}

/// The lines of a `metrics.jsonl`. A last line cut short (a process killed while writing it)
/// is left out; any other line that is not JSON is an error naming the line.
pub fn read_metrics(path: &Path) -> anyhow::Result<Vec<Value>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let n = text.lines().count();
    let mut lines = Vec::with_capacity(n);
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<Value>(line) {
            Ok(v) => lines.push(renamed(v)),
            Err(_) if i + 1 == n && !text.ends_with('\n') => {}
            Err(e) => anyhow::bail!("{} line {}: not JSON ({e})", path.display(), i + 1),
        }
    }
    Ok(lines)
}

/// A line of an older run under today's names ([`crate::service::metrics::RENAMED`]).
fn renamed(mut line: Value) -> Value {
    if let Some(o) = line.as_object_mut() {
        for (old, new) in crate::service::metrics::RENAMED {
            if let Some(v) = o.remove(*old) {
                o.entry(new.to_string()).or_insert(v);
            }
        }
    }
    line
}

/// One evaluation of a run: after `env_steps` steps, the mean return over the evaluation's
/// episodes and their standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EvalPoint {
    pub env_steps: f64,
    pub eval_return: f64,
    pub eval_return_std: f64,
}

/// A run's history as its `metrics.jsonl` tells it, once what a resume threw away is removed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Timeline {
    /// The evaluations of the run's surviving history, in order.
    pub evals: Vec<EvalPoint>,
    /// Learner processes that wrote the file (a `"stage": "resume"` line or a restart from 0
    /// starts a new one).
    pub launches: usize,
    /// `env_steps` and `wall_s` (training seconds over every launch) of the last line.
    pub env_steps: u64,
    pub wall_s: f64,
}

impl Timeline {
    /// Reads the history from metrics lines. A resumed learner continues from a checkpoint
    /// that may be older than the last lines its predecessor wrote: at its `"resume"` line
    /// (whose `env_steps` are the checkpoint's), every evaluation after that step count is
    /// dropped, because that part of the run was lost and is run again. A learner that started
    /// over (no checkpoint) writes lines from a smaller step count on; the same rule applies.
    pub fn from_lines(lines: &[Value]) -> Self {
        let mut t = Timeline::default();
        let mut previous: Option<u64> = None;
        for line in lines {
            let steps = line["env_steps"].as_u64().unwrap_or(0);
            let resumed = line["stage"] == "resume";
            if resumed || previous.is_some_and(|p| steps < p) || previous.is_none() {
                t.launches += 1;
                t.evals.retain(|p| p.env_steps <= steps as f64);
            }
            previous = Some(steps);
            if let Some(ret) = line["eval_return"].as_f64() {
                t.evals.push(EvalPoint {
                    env_steps: steps as f64,
                    eval_return: ret,
                    eval_return_std: line["eval_return_std"].as_f64().unwrap_or(f64::NAN),
                });
            }
            t.env_steps = steps;
            t.wall_s = line["wall_s"].as_f64().unwrap_or(t.wall_s);
        }
        t
    }

    /// The timeline of the run in `dir`.
    pub fn of_run(dir: &Path) -> anyhow::Result<Self> {
        Ok(Self::from_lines(&read_metrics(&dir.join("metrics.jsonl"))?))
    }
}

/// The fields of `lines` that [`series`] can draw: every top-level field with a number in some
/// line (`env_steps`, `losses/qf_loss`, …), `eval_return` among them when an evaluation finished.
pub fn numeric_fields(lines: &[Value]) -> std::collections::BTreeSet<String> {
    let mut names = std::collections::BTreeSet::new();
    for line in lines {
        if let Some(o) = line.as_object() {
            names.extend(o.iter().filter(|(_, v)| v.is_number()).map(|(k, _)| k.clone()));
        }
    }
    names
}

/// The `(env_steps, value, std)` points of metrics field `field` over a run's surviving history
/// (the same rule as [`Timeline::from_lines`]); `std` is `eval_return_std` for `eval_return`,
/// NaN otherwise.
pub fn series(lines: &[Value], field: &str) -> Vec<(f64, f64, f64)> {
    if field == "eval_return" {
        return Timeline::from_lines(lines).evals.iter().map(|p| (p.env_steps, p.eval_return, p.eval_return_std)).collect();
    }
    let mut points: Vec<(f64, f64, f64)> = Vec::new();
    let mut previous: Option<u64> = None;
    for line in lines {
        let steps = line["env_steps"].as_u64().unwrap_or(0);
        if line["stage"] == "resume" || previous.is_some_and(|p| steps < p) {
            points.retain(|p| p.0 <= steps as f64);
        }
        previous = Some(steps);
        if let Some(v) = line[field].as_f64() {
            points.push((steps as f64, v, f64::NAN));
        }
    }
    points
}

/// The runner's own record of a cell, `<cell>/cell.json`: every launch of its learner.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CellRecord {
    /// `task/method/seed-n`.
    pub cell: String,
    pub run_name: String,
    pub launches: Vec<Launch>,
    /// Set when `summary.json` was written by [`finish_from_checkpoint`], not the learner.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finished_from_checkpoint: Option<String>,
}

/// One start of a cell's learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Launch {
    /// `fresh` (`--run-dir`) or `resume` (`--resume`).
    pub mode: String,
    /// Seconds since the Unix epoch.
    pub started_at: f64,
    /// `None` while it runs, or when the runner was killed before it ended.
    pub ended_at: Option<f64>,
    /// `done`, `stopped` (by a signal, resumable), `failed: …`; `None` as `ended_at`.
    pub outcome: Option<String>,
    /// The host it ran on, and the SLURM job if any.
    pub host: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm_job: Option<String>,
    /// The learner's process id.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid: Option<u32>,
}

impl CellRecord {
    pub fn path(dir: &Path) -> PathBuf {
        dir.join("cell.json")
    }

    /// The record in `dir`, or `None` if there is none (a cell never started by this runner).
    pub fn read(dir: &Path) -> anyhow::Result<Option<Self>> {
        let path = Self::path(dir);
        match std::fs::read_to_string(&path) {
            Ok(text) => Ok(Some(serde_json::from_str(&text).with_context(|| format!("{} is not a cell record", path.display()))?)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
        }
    }

    /// Writes the record whole or not at all (temporary file, rename).
    pub fn write(&self, dir: &Path) -> anyhow::Result<()> {
        write_atomically(&Self::path(dir), serde_json::to_string_pretty(self)?.as_bytes())
    }

    /// Closes a last launch left open by a runner that stopped (was killed) before its learner
    /// ended; call it only with the cell's lock held or free (no learner alive). The launch
    /// ends when `metrics.jsonl` was last written; `done` says whether the cell is done now.
    /// Returns whether anything changed.
    pub fn settle(&mut self, dir: &Path, done: bool) -> bool {
        let Some(last) = self.launches.last_mut() else { return false };
        if last.ended_at.is_some() {
            return false;
        }
        let modified = std::fs::metadata(dir.join("metrics.jsonl"))
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_secs_f64());
        last.ended_at = Some(modified.unwrap_or_else(now_unix).max(last.started_at));
        last.outcome = Some(if done {
            "done".into()
        } else {
            "ended unwatched: the runner stopped before this learner ended".into()
        });
        true
    }

    /// Wall-clock seconds of the launches that ended.
    pub fn wall_s(&self) -> f64 {
        self.launches.iter().filter_map(|l| l.ended_at.map(|e| e - l.started_at)).sum()
    }
}

pub use crate::files::write_atomically;
use crate::files::ExclusiveLock;

/// Seconds since the Unix epoch.
pub fn now_unix() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// If the newest usable checkpoint of the run in `dir` is its final one (the run reached
/// `budget` and its final evaluation) while `summary.json` is missing (the learner died between
/// the two), writes `summary.json` from the checkpoint and returns the checkpoint's path.
///
/// The summary has the learner's fields, taken from the checkpoint's counters, and one more,
/// `"written_by"`, naming the checkpoint; its `wall_s` is the run's training seconds over every
/// launch (the learner's own summary counts its last launch only). The checkpoint is read and
/// verified whole (magic, version, checksum), as `--resume` would.
pub fn finish_from_checkpoint(dir: &Path, budget: u64) -> anyhow::Result<Option<PathBuf>> {
    let checkpoints = crate::service::checkpoint::CheckpointDir::new(dir, usize::MAX);
    let outcome = checkpoints
        .load_latest()
        .with_context(|| format!("cannot list the checkpoints in {}", checkpoints.path().display()))?;
    let Some((path, checkpoint)) = outcome.found else { return Ok(None) };
    let m = &checkpoint.meta;
    if !m.complete || m.env_steps < budget {
        return Ok(None);
    }
    let replay_ratio = if m.stage2_env_steps > 0 { m.updates as f64 / m.stage2_env_steps as f64 } else { 0.0 };
    let summary = serde_json::json!({
        "env": m.env,
        "representation": m.representation,
        "env_steps": m.env_steps,
        "updates": m.updates,
        "policy_version": m.weights_version,
        "replay_ratio": replay_ratio,
        "eval_returns": m.eval_returns,
        "stopped_early": false,
        "wall_s": m.wall_s,
        "written_by": format!("acr-grid, from the final checkpoint {} (the learner ended before writing this file)", path.display()),
    });
    write_atomically(&dir.join("summary.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    Ok(Some(path))
}


/// The first field (with its value in the grid's config and in the cell folder's) where the
/// config the grid gives a cell differs from the one its folder was run with (`config.toml`),
/// apart from the fields a resume may change. `None` when they agree.
pub fn config_mismatch(planned: &toml::Table, in_folder: &toml::Table) -> Option<(String, String, String)> {
    // The fields a resumed run may change and those neither run reads (the learner's rules),
    // and `run.name`, which the grid sets per cell.
    let (planned, in_folder) = (resolved(planned), resolved(in_folder));
    crate::config::first_difference(&planned, &in_folder, |k| {
        crate::config::resume_may_change(k) || k == "run.name" || crate::config::unread_by_both(&planned, &in_folder, k)
    })
}

/// `config` resolved by this build and written out again, so that both sides of a comparison
/// hold every field (one added since a folder was run has its default, which that run used) in
/// one spelling (`1e-8` and its `f32` round trip compare equal). A table this build cannot
/// resolve is compared as it is.
fn resolved(config: &toml::Table) -> toml::Value {
    let text = toml::to_string(config).unwrap_or_default();
    // Through the TOML text the learner writes (`to_toml`), not `toml::Value::try_from`, which
    // widens an `f32` (1e-8 would read 0.00000000999999993922529 in a message).
    crate::config::LearnerConfig::from_toml(&text, &[], Path::new("config.toml"))
        .ok()
        .and_then(|c| c.to_toml().parse::<toml::Table>().ok())
        .map_or_else(|| toml::Value::Table(config.clone()), toml::Value::Table)
}

/// The cell folder's `config.toml` (the config its learner resolved), if it has one, with the
/// fields that moved since it was written under their new names
/// ([`crate::config::rename_moved`], as [`read_metrics`] renames old metrics), so that a folder
/// an older build ran compares with the grid's config field by field.
pub fn folder_config(dir: &Path) -> anyhow::Result<Option<toml::Table>> {
    let path = dir.join("config.toml");
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let mut config: toml::Table = text.parse().with_context(|| format!("{} is not TOML", path.display()))?;
            crate::config::rename_moved(&mut config);
            Ok(Some(config))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
    }
}

/// `run.name` of the cell folder's `config.toml`, if it has one.
pub fn folder_run_name(dir: &Path) -> Option<String> {
    let config = folder_config(dir).ok()??;
    config.get("run")?.get("name")?.as_str().map(String::from)
}

/// Removes the iceoryx2 files of run `run_name` (those whose names start with the run's prefix,
/// `protocol::names::file_prefix`) from `dirs` and the folders below them, and returns how many
/// it removed. Call it only with the cell's lock held and no hand-started actors (every process
/// of the run is then gone): a learner killed while it was creating its services (SIGKILL, or
/// a signal before its handlers were installed) can leave a half-made service that no dead-node
/// clean-up reaches, and the next learner of the run could never create its services again.
pub fn remove_stale_ipc_files(run_name: &str, dirs: &[&Path]) -> usize {
    let Ok(run_id) = protocol::RunId::new(run_name.to_string()) else { return 0 };
    let prefix = protocol::names::file_prefix(&run_id);
    fn walk(dir: &Path, prefix: &str, depth: usize, removed: &mut usize) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for entry in entries.flatten() {
            let path = entry.path();
            let Ok(kind) = entry.file_type() else { continue };
            if kind.is_dir() {
                if depth < 3 {
                    walk(&path, prefix, depth + 1, removed);
                }
            } else if entry.file_name().to_string_lossy().starts_with(prefix) && std::fs::remove_file(&path).is_ok() {
                *removed += 1;
            }
        }
    }
    let mut removed = 0;
    for dir in dirs {
        walk(dir, &prefix, 0, &mut removed);
    }
    removed
}

/// The exclusive lock of a cell folder (see the module docs), released on drop.
#[derive(Debug)]
pub struct CellLock {
    lock: ExclusiveLock,
}

impl CellLock {
    /// Takes the lock of the cell in `dir` (creating the folder), or `None` if another process
    /// holds it.
    pub fn try_acquire(dir: &Path) -> anyhow::Result<Option<Self>> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create the cell folder {}", dir.display()))?;
        Ok(ExclusiveLock::try_acquire(&dir.join(".lock"))?.ok().map(|lock| Self { lock }))
    }

    /// Whether some process holds the lock of the cell in `dir` now.
    pub fn is_held(dir: &Path) -> bool {
        if !dir.join(".lock").exists() {
            return false;
        }
        matches!(Self::try_acquire(dir), Ok(None))
    }

    /// The lock's file descriptor, for a child process to inherit.
    pub fn raw_fd(&self) -> i32 {
        self.lock.raw_fd()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    struct Dir(PathBuf);
    impl Dir {
        fn new(tag: &str) -> Self {
            let dir = std::env::temp_dir().join(format!("acr-grid-cell-{tag}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }
    }
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn a_folder_run_with_the_grids_config_matches_it_f32_fields_included() {
        let d = Dir::new("folder-config");
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/configs/quickstart.toml");
        let config = crate::config::LearnerConfig::load(&path, &[]).unwrap();
        // The grid's side: `learner --check`'s text; the folder's: what the learner wrote.
        let planned: toml::Table = config.to_toml().parse().unwrap();
        std::fs::write(d.0.join("config.toml"), config.to_toml()).unwrap();
        let in_folder = folder_config(&d.0).unwrap().unwrap();
        assert_eq!(config_mismatch(&planned, &in_folder), None);
    }

    /// A folder run before issue 34 moved `td3.hidden`, `td3.batch_size` and `td3.buffer_size`
    /// (every committed cell of deploy/results) compares under their new names.
    #[test]
    fn a_folder_run_before_the_shared_knobs_moved_compares_under_their_new_names() {
        let d = Dir::new("folder-config-moved");
        let text = "[run]\nenv = \"pusher\"\n[policy]\nhidden = 64\n";
        let config = crate::config::LearnerConfig::from_toml(text, &[], Path::new("t.toml")).unwrap();
        let planned: toml::Table = config.to_toml().parse().unwrap();
        // What a build before the move wrote: the same values, under [td3].
        let mut older = planned.clone();
        let mut td3 = older.remove("td3").unwrap().as_table().unwrap().clone();
        for section in ["policy", "replay"] {
            td3.extend(older.remove(section).unwrap().as_table().unwrap().clone());
        }
        assert_eq!(td3["hidden"].as_integer(), Some(64));
        older.insert("td3".into(), toml::Value::Table(td3));
        std::fs::write(d.0.join("config.toml"), toml::to_string(&older).unwrap()).unwrap();
        let in_folder = folder_config(&d.0).unwrap().unwrap();
        assert_eq!(in_folder["policy"]["hidden"].as_integer(), Some(64));
        assert_eq!(config_mismatch(&planned, &in_folder), None);
        // A grid that changed one of them now is told so, under the new name.
        let narrower = crate::config::LearnerConfig::from_toml(text, &["policy.hidden=32".into()], Path::new("t.toml")).unwrap();
        let narrower: toml::Table = narrower.to_toml().parse().unwrap();
        assert_eq!(config_mismatch(&narrower, &in_folder), Some(("policy.hidden".into(), "32".into(), "64".into())));
    }

    #[test]
    fn states_follow_the_files_the_learner_writes() {
        let d = Dir::new("states");
        assert_eq!(state(&d.0, 1000), CellState::NotStarted);
        std::fs::write(d.0.join("config.toml"), "").unwrap();
        assert_eq!(state(&d.0, 1000), CellState::NotStarted, "config.toml alone is not a run");
        std::fs::write(d.0.join("metrics.jsonl"), "{\"env_steps\":400}\n{\"env_steps\":500}\n{\"env_st").unwrap();
        assert_eq!(state(&d.0, 1000), CellState::Interrupted { why: "no summary.json".into(), env_steps: 500 });
        std::fs::write(d.0.join("summary.json"), json!({"env_steps": 600, "stopped_early": true}).to_string()).unwrap();
        assert_eq!(state(&d.0, 1000), CellState::Interrupted { why: "stopped early".into(), env_steps: 600 });
        std::fs::write(d.0.join("summary.json"), json!({"env_steps": 1004, "stopped_early": false}).to_string()).unwrap();
        assert_eq!(state(&d.0, 1000), CellState::Done);
        assert!(matches!(state(&d.0, 2000), CellState::Interrupted { env_steps: 1004, .. }), "a raised budget continues it");
    }

    fn line(stage: &str, steps: u64, eval: Option<f64>) -> Value {
        let mut v = json!({"stage": stage, "env_steps": steps, "wall_s": steps as f64 / 100.0});
        if let Some(e) = eval {
            v["eval_return"] = json!(e);
            v["eval_return_std"] = json!(1.0);
        }
        v
    }

    #[test]
    fn a_resume_drops_the_evaluations_its_checkpoint_did_not_keep() {
        let lines = vec![
            line("random", 0, None),
            line("policy", 1000, Some(-5.0)),
            line("policy", 2000, Some(-4.0)),
            line("policy", 2500, None),
            // Killed at 2500; the checkpoint it resumes from was taken at 1500.
            line("resume", 1500, None),
            line("policy", 2000, Some(-3.0)),
            line("policy", 3000, Some(-2.0)),
        ];
        let t = Timeline::from_lines(&lines);
        let evals: Vec<(f64, f64)> = t.evals.iter().map(|p| (p.env_steps, p.eval_return)).collect();
        assert_eq!(evals, vec![(1000.0, -5.0), (2000.0, -3.0), (3000.0, -2.0)]);
        assert_eq!(t.launches, 2);
        assert_eq!(t.env_steps, 3000);
        assert_eq!(t.wall_s, 30.0);
    }

    #[test]
    fn a_run_started_over_keeps_only_its_new_history() {
        let lines = vec![line("random", 0, None), line("random", 300, None), line("random", 0, None), line("policy", 900, Some(1.0))];
        let t = Timeline::from_lines(&lines);
        assert_eq!(t.launches, 2);
        assert_eq!(t.evals.len(), 1);
    }

    #[test]
    fn config_mismatches_ignore_what_a_resume_may_change() {
        let a: toml::Table = "[run]\nname = \"a\"\nseed = 0\ntotal_env_steps = 10\n[actors]\nprocesses = 2\n[policy]\nhidden = 32\n".parse().unwrap();
        let b: toml::Table = "[run]\nname = \"b\"\nseed = 0\ntotal_env_steps = 99\n[actors]\nprocesses = 1\n[policy]\nhidden = 32\n".parse().unwrap();
        assert_eq!(config_mismatch(&a, &b), None);
        let c: toml::Table = "[run]\nname = \"a\"\nseed = 0\n[policy]\nhidden = 64\n".parse().unwrap();
        assert_eq!(config_mismatch(&a, &c), Some(("policy.hidden".into(), "32".into(), "64".into())));
    }

    /// A TD3 cell run before an ACR-only default moved is the same run; an ACR cell is not.
    #[test]
    fn config_mismatches_skip_what_the_representation_does_not_read() {
        let cell = |representation: &str, lambda: f64| -> toml::Table {
            format!("[run]\nname = \"a\"\nenv = \"pusher\"\nrepresentation = \"{representation}\"\n[acr]\nlambda = {lambda}\n").parse().unwrap()
        };
        assert_eq!(config_mismatch(&cell("identity", 0.1), &cell("identity", 1e-4)), None);
        assert_eq!(config_mismatch(&cell("dyne", 0.1), &cell("dyne", 1e-4)), None);
        assert_eq!(config_mismatch(&cell("acr", 0.1), &cell("acr", 1e-4)).map(|m| m.0), Some("acr.lambda".to_string()));
        // A field every representation reads is still compared.
        let mut other = cell("identity", 1e-4);
        other["acr"].as_table_mut().unwrap().insert("k".into(), toml::Value::Integer(8));
        assert_eq!(config_mismatch(&cell("identity", 1e-4), &other).map(|m| m.0), Some("acr.k".to_string()));
    }

    /// A folder run by an older build lacks fields added since (at their defaults) and spells
    /// `f32` values as written; neither is a change.
    #[test]
    fn config_mismatches_see_through_new_defaults_and_float_spelling() {
        let text = "[run]\nname = \"a\"\nenv = \"reacher-vertical\"\n[acr]\nadam_eps = 1e-8\n";
        let config = crate::config::LearnerConfig::from_toml(text, &[], Path::new("t.toml")).unwrap();
        let toml::Value::Table(planned) = toml::Value::try_from(&config).unwrap() else { panic!("a table") };
        let mut older = planned.clone();
        older.get_mut("schedule").and_then(|v| v.as_table_mut()).unwrap().remove("random_scale_min");
        older.get_mut("acr").and_then(|v| v.as_table_mut()).unwrap().insert("adam_eps".into(), toml::Value::Float(1e-8));
        assert_eq!(config_mismatch(&planned, &older), None);
        older.get_mut("acr").and_then(|v| v.as_table_mut()).unwrap().insert("adam_eps".into(), toml::Value::Float(1e-7));
        assert_eq!(config_mismatch(&planned, &older).map(|m| m.0), Some("acr.adam_eps".to_string()));
    }

    #[test]
    fn stale_ipc_files_of_one_run_are_removed_and_no_others() {
        let d = Dir::new("ipc");
        std::fs::create_dir_all(d.0.join("services")).unwrap();
        let prefix = |run: &str| protocol::names::file_prefix(&protocol::RunId::new(run).unwrap());
        let (a, ab) = (prefix("run-a"), prefix("run-ab"));
        let other_user = protocol::names::file_prefix_of(protocol::names::uid() + 1, &protocol::RunId::new("run-a").unwrap(), None);
        for name in [format!("{a}1.service"), format!("services/{a}2.service"), format!("{ab}3.service"), format!("{other_user}4.service"), "other".into()] {
            std::fs::write(d.0.join(name), "").unwrap();
        }
        assert_eq!(remove_stale_ipc_files("run-a", &[&d.0]), 2);
        assert!(!d.0.join(format!("services/{a}2.service")).exists());
        assert!(d.0.join(format!("{ab}3.service")).exists(), "another run's files stay");
        assert!(d.0.join(format!("{other_user}4.service")).exists(), "another user's files stay");
        assert!(d.0.join("other").exists());
    }

    #[test]
    fn the_lock_is_exclusive_until_dropped() {
        let d = Dir::new("lock");
        let lock = CellLock::try_acquire(&d.0).unwrap().expect("free at first");
        assert!(CellLock::is_held(&d.0));
        assert!(CellLock::try_acquire(&d.0).unwrap().is_none());
        drop(lock);
        assert!(!CellLock::is_held(&d.0));
        assert!(CellLock::try_acquire(&d.0).unwrap().is_some());
    }

    #[test]
    fn records_read_back_and_count_ended_launches() {
        let d = Dir::new("record");
        assert_eq!(CellRecord::read(&d.0).unwrap(), None);
        let launch = |s: f64, e: Option<f64>| Launch {
            mode: "fresh".into(),
            started_at: s,
            ended_at: e,
            outcome: e.map(|_| "done".into()),
            host: "h".into(),
            slurm_job: None,
            pid: Some(7),
        };
        let record = CellRecord {
            cell: "t/m/seed-0".into(),
            run_name: "r".into(),
            launches: vec![launch(10.0, Some(15.0)), launch(20.0, None), launch(30.0, Some(32.5))],
            finished_from_checkpoint: None,
        };
        record.write(&d.0).unwrap();
        let back = CellRecord::read(&d.0).unwrap().unwrap();
        assert_eq!(back, record);
        assert_eq!(back.wall_s(), 7.5);
    }
}
