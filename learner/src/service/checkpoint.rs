//! Checkpoints: the whole state of a run in one file, written atomically by its own thread.
//!
//! A checkpoint holds the run's counters and schedule (`env_steps`, `updates`, the weights and
//! representation versions, the evaluation and representation-update schedule, the stage),
//! the training thread's RNG, the representation's training state
//! ([`crate::repr::Representation::state_to_bytes`]), the algorithm's
//! ([`crate::algo::Algorithm::state_to_bytes`]; TD3's: networks, targets, Adam moments, its
//! RNG), both replay buffers (`D_r`, `D`, as the sections
//! of their own file format) and the resolved config.
//!
//! # File format (version 2)
//! A [`crate::frame`] of kind [`CHECKPOINT_KIND`] (magic `ACRCKPT`): a structured section
//! (the [`CheckpointMeta`], the resolved config as TOML, and whether the representation and
//! algorithm states are present: a checkpoint taken before pre-training has neither), the
//! representation state and the algorithm state as bytes sections when present (each a frame
//! of its own; which algorithm and representation wrote them is the config's
//! `run.algorithm` and `run.representation`), then the sections of `D_r` and of `D` ([`ChunkReplay::write_sections`]). Magic,
//! version, length and checksum are checked before any section is parsed, each section has
//! its own checks on top, and the file is written and read in blocks (never whole in memory).
//! Version 1 (length-prefixed parts, FNV-1a) is refused by its version.
//!
//! # Files
//! `runs/<name>/checkpoints/ckpt-<seq>-<env_steps>.acrck`, `seq` counting up over the run
//! (resumes included). Written as `.ckpt-<seq>.tmp`, `fsync`ed, renamed, and the folder
//! `fsync`ed; then all but the newest `checkpoint.keep` are removed. A failed write (a full
//! disk) removes its temporary file and leaves the earlier checkpoints as they were.

use std::io::{BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use protocol::exit::BadInput;
use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::config::LearnerConfig;
use crate::frame::{FrameError, FrameReader, FrameWriter, Kind};
use crate::replay::{ChunkReplay, ReplayError};

/// The checkpoint's frame ([`crate::frame`]); its version is the checkpoint format version this
/// build writes and reads. 2: the frame (1 had length-prefixed parts, JSON meta, FNV-1a).
pub const CHECKPOINT_KIND: Kind = Kind {
    magic: *b"ACRCKPT\0",
    version: 2,
    name: "an ACR checkpoint",
    old_version_hint: " (it was written by an older build: start a new run, or resume this one with the build that wrote it)",
};

/// Why a checkpoint cannot be used. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Unreadable, foreign, of another version, damaged (truncated, checksum) or not laid out
    /// as this build reads it: the frame's error, which names the file.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// A well-formed frame whose replay buffers do not hold up (impossible sizes or records).
    #[error("checkpoint {path}: damaged: {what}")]
    Damaged { path: PathBuf, what: String },
}

/// The run's counters and schedule at the checkpoint (in the file's first section).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Counts up over the run, resumes included; orders the files.
    pub seq: u64,
    pub env: String,
    pub representation: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub k: usize,
    pub latent_dim: usize,
    /// Stage 1 (collection and pre-training) is over. When false, the representation and algorithm
    /// states are absent and are rebuilt from the seed on resume.
    pub stage1_done: bool,
    pub env_steps: u64,
    /// Environment steps when stage 1's collection ended (0 before).
    pub stage1_env_steps: u64,
    pub stage2_env_steps: u64,
    pub updates: u64,
    pub weights_version: u64,
    pub actor_policy_version: u64,
    pub representation_version: u64,
    pub next_eval_at: u64,
    pub next_repr_update_at: u64,
    /// An evaluation was running: the resumed run starts it again.
    pub eval_pending: bool,
    pub eval_returns: Vec<f64>,
    /// `(weights version, updates when published)`, for the policy lag.
    pub published: Vec<(u64, u64)>,
    /// The training thread's ChaCha8 RNG: seed, stream, word position (as two `u64`, low first).
    pub rng_seed: [u8; 32],
    pub rng_stream: u64,
    pub rng_word_pos: [u64; 2],
    /// `(chunk, i)` samples in `D`, and chunks in `D_r`, as in `metrics.jsonl`.
    pub replay_size: u64,
    pub random_replay_size: u64,
    /// Learner processes that have run this run before this checkpoint's (1 for a fresh run).
    pub launches: u64,
    /// Actor restarts so far over the run.
    pub actor_restarts: u64,
    /// Training-thread seconds so far over the run.
    pub wall_s: f64,
    /// The run had reached its end (budget spent, final evaluation done).
    pub complete: bool,
}

/// A whole checkpoint in memory.
#[derive(Clone)]
pub struct Checkpoint {
    pub meta: CheckpointMeta,
    /// The resolved config (TOML).
    pub config: String,
    pub repr: Option<Vec<u8>>,
    /// The algorithm's state ([`crate::algo::Algorithm::state_to_bytes`]).
    pub algorithm: Option<Vec<u8>>,
    pub d_r: ChunkReplay,
    pub d: ChunkReplay,
}

/// The checkpoint's first section.
#[derive(Serialize, Deserialize)]
struct CheckpointHead {
    meta: CheckpointMeta,
    config: String,
    has_repr: bool,
    has_algorithm: bool,
}

impl Checkpoint {
    /// Writes the file's bytes (see the module docs) through `out`, streamed; returns their
    /// number.
    pub fn write_to<W: Write>(&self, out: W) -> std::io::Result<u64> {
        let mut w = FrameWriter::new(out, &CHECKPOINT_KIND)?;
        w.structured(&CheckpointHead {
            meta: self.meta.clone(),
            config: self.config.clone(),
            has_repr: self.repr.is_some(),
            has_algorithm: self.algorithm.is_some(),
        })?;
        for bytes in [&self.repr, &self.algorithm].into_iter().flatten() {
            w.bytes(bytes)?;
        }
        self.d_r.write_sections(&mut w)?;
        self.d.write_sections(&mut w)?;
        Ok(w.finish()?.1)
    }

    /// The file's bytes in memory.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.write_to(&mut out).expect("writing a checkpoint to memory cannot fail");
        out
    }

    /// Reads the checkpoint file at `path`, streamed. Nothing is half-read: any damage is an
    /// error.
    pub fn read(path: &Path) -> Result<Self, CheckpointError> {
        let r = FrameReader::open_file(path, &CHECKPOINT_KIND, format!("checkpoint {}", path.display()))?;
        Self::read_frame(r, path)
    }

    /// Parses a checkpoint file's bytes; `path` names it in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, CheckpointError> {
        let r = FrameReader::open_slice(bytes, &CHECKPOINT_KIND, format!("checkpoint {}", path.display()))?;
        Self::read_frame(r, path)
    }

    fn read_frame<R: Read + Seek>(mut r: FrameReader<R>, path: &Path) -> Result<Self, CheckpointError> {
        let head: CheckpointHead = r.structured("head: meta, config, parts present")?;
        let repr = if head.has_repr { Some(r.bytes("representation state")?) } else { None };
        let algorithm = if head.has_algorithm { Some(r.bytes("algorithm state")?) } else { None };
        let replay = |r: &mut FrameReader<R>, name: &str| {
            ChunkReplay::read_sections(r, name).map_err(|e| match e {
                ReplayError::Frame(e) => CheckpointError::Frame(e),
                other => CheckpointError::Damaged { path: path.to_path_buf(), what: format!("{name}: {other}") },
            })
        };
        let d_r = replay(&mut r, "D_r")?;
        let d = replay(&mut r, "D")?;
        r.finish()?;
        Ok(Self { meta: head.meta, config: head.config, repr, algorithm, d_r, d })
    }
}

/// What one write did, for the log.
#[derive(Debug, Clone)]
pub struct Written {
    pub path: PathBuf,
    pub bytes: u64,
    /// Seconds spent serialising, writing, syncing and renaming.
    pub seconds: f64,
}

/// The run's `checkpoints/` folder.
#[derive(Debug, Clone)]
pub struct CheckpointDir {
    dir: PathBuf,
    keep: usize,
}

impl CheckpointDir {
    /// `run_dir/checkpoints`, keeping the newest `keep` (at least 1).
    pub fn new(run_dir: &Path, keep: usize) -> Self {
        Self { dir: run_dir.join("checkpoints"), keep: keep.max(1) }
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    fn file_name(meta: &CheckpointMeta) -> String {
        format!("ckpt-{:06}-{:012}.acrck", meta.seq, meta.env_steps)
    }

    fn temp_name(seq: u64) -> String {
        format!(".ckpt-{seq:06}.tmp")
    }

    /// Writes `checkpoint` atomically (temporary file, fsync, rename, fsync of the folder),
    /// then removes all but the newest `keep`. On an error the temporary file is removed and
    /// the earlier checkpoints are untouched.
    pub fn write(&self, checkpoint: &Checkpoint) -> std::io::Result<Written> {
        let started = Instant::now();
        std::fs::create_dir_all(&self.dir)?;
        let temp = self.dir.join(Self::temp_name(checkpoint.meta.seq));
        let path = self.dir.join(Self::file_name(&checkpoint.meta));
        let result = (|| {
            let mut out = BufWriter::with_capacity(1 << 20, std::fs::File::create(&temp)?);
            let bytes = checkpoint.write_to(&mut out)?;
            let file = out.into_inner().map_err(|e| e.into_error())?;
            file.sync_all()?;
            drop(file);
            std::fs::rename(&temp, &path)?;
            std::fs::File::open(&self.dir)?.sync_all()?;
            Ok(bytes)
        })();
        let bytes = match result {
            Ok(bytes) => bytes,
            Err(e) => {
                let _ = std::fs::remove_file(&temp);
                return Err(e);
            }
        };
        self.prune()?;
        Ok(Written { path, bytes, seconds: started.elapsed().as_secs_f64() })
    }

    /// The checkpoint files, oldest first (by sequence number).
    pub fn list(&self) -> std::io::Result<Vec<PathBuf>> {
        let entries = match std::fs::read_dir(&self.dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(e),
        };
        let mut files: Vec<(u64, PathBuf)> = Vec::new();
        for entry in entries {
            let path = entry?.path();
            let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
            let Some(rest) = name.strip_prefix("ckpt-").and_then(|r| r.strip_suffix(".acrck")) else { continue };
            if let Some(seq) = rest.split('-').next().and_then(|s| s.parse::<u64>().ok()) {
                files.push((seq, path));
            }
        }
        files.sort();
        Ok(files.into_iter().map(|(_, p)| p).collect())
    }

    fn prune(&self) -> std::io::Result<()> {
        let files = self.list()?;
        for old in files.iter().take(files.len().saturating_sub(self.keep)) {
            std::fs::remove_file(old)?;
        }
        Ok(())
    }

    /// Removes temporary files a killed learner left behind.
    pub fn remove_stale_temporaries(&self) {
        let Ok(entries) = std::fs::read_dir(&self.dir) else { return };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with(".ckpt-") && name.ends_with(".tmp") {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }

    /// The newest checkpoint that reads back whole, trying older ones when a newer one is
    /// refused (each refusal is logged and returned). `Ok(None)` when there are none at all.
    pub fn load_latest(&self) -> std::io::Result<LoadOutcome> {
        let mut refused = Vec::new();
        for path in self.list()?.into_iter().rev() {
            match Checkpoint::read(&path) {
                Ok(checkpoint) => return Ok(LoadOutcome { found: Some((path, checkpoint)), refused }),
                Err(e) => {
                    tracing::error!("{e}; trying the checkpoint before it");
                    refused.push(e);
                }
            }
        }
        Ok(LoadOutcome { found: None, refused })
    }
}

/// What [`CheckpointDir::load_latest`] found.
pub struct LoadOutcome {
    pub found: Option<(PathBuf, Checkpoint)>,
    /// Newer checkpoints that were refused, newest first.
    pub refused: Vec<CheckpointError>,
}

/// Where `--resume` continues the run in `run_dir` (configured by `config`) from: the newest
/// checkpoint in `checkpoints` that reads back whole (older ones are tried when a newer one is
/// refused), `Ok(None)` when the run has none yet (it starts over, appending to its metrics).
/// Refused, with nothing changed: a folder that holds no run (no `metrics.jsonl`), a
/// checkpoint whose stored config differs from `config` outside what a resumed run may change
/// ([`LearnerConfig::resume_mismatch`]), a run that is already complete, and a folder whose
/// checkpoints are all unreadable. (Temporary files a killed writer left behind are removed by
/// [`CheckpointWriter::start`].)
pub fn resume_point(
    run_dir: &Path,
    checkpoints: &CheckpointDir,
    config: &LearnerConfig,
) -> anyhow::Result<Option<(PathBuf, Checkpoint)>> {
    let metrics_path = run_dir.join("metrics.jsonl");
    if !metrics_path.is_file() {
        anyhow::bail!(BadInput::new(format!(
            "nothing to resume in {}: it holds no run ({} is missing); start a new run without --resume",
            run_dir.display(),
            metrics_path.display()
        )));
    }
    let outcome = checkpoints
        .load_latest()
        .with_context(|| format!("cannot list the checkpoints in {}", checkpoints.path().display()))?;
    match outcome.found {
        Some((path, checkpoint)) => {
            let theirs = LearnerConfig::from_toml(&checkpoint.config, &[], &path)
                .with_context(|| format!("the config stored in checkpoint {}", path.display()))?;
            if let Some((field, in_checkpoint, in_config)) = theirs.resume_mismatch(config) {
                anyhow::bail!(BadInput::new(format!(
                    "cannot resume from {}: `{field}` is {in_checkpoint} in the checkpoint but {in_config} in the config \
                     (a resumed run keeps its task, sizes and hyperparameters; only [actors], [checkpoint], gym.python, \
                     run.total_env_steps, schedule.metrics_interval_s and the budget's inputs schedule.from_budget and \
                     schedule.max_random_steps may change)",
                    path.display()
                )));
            }
            let m = &checkpoint.meta;
            if m.complete && m.env_steps >= config.run.total_env_steps {
                anyhow::bail!(BadInput::new(format!(
                    "the run in {} is already complete ({} of run.total_env_steps = {} environment steps); \
                     raise run.total_env_steps (e.g. --set run.total_env_steps=…) to continue it",
                    run_dir.display(),
                    m.env_steps,
                    config.run.total_env_steps
                )));
            }
            tracing::info!(
                checkpoint = %path.display(), env_steps = m.env_steps, updates = m.updates,
                replay_size = m.replay_size, random_replay_size = m.random_replay_size,
                stage1_done = m.stage1_done, refused_newer = outcome.refused.len(), "resuming"
            );
            Ok(Some((path, checkpoint)))
        }
        None if !outcome.refused.is_empty() => {
            let reasons: Vec<String> = outcome.refused.iter().map(|e| e.to_string()).collect();
            anyhow::bail!(BadInput::new(format!(
                "no usable checkpoint in {} ({} refused: {}); nothing was changed",
                checkpoints.path().display(),
                reasons.len(),
                reasons.join("; ")
            )));
        }
        None => {
            tracing::warn!(
                "no checkpoint in {} (the run was stopped before the end of stage 1's collection): the run starts over, appending to {}",
                checkpoints.path().display(),
                metrics_path.display()
            );
            Ok(None)
        }
    }
}

/// Counters shared by the writer thread and the training thread (for `metrics.jsonl`).
#[derive(Debug, Default)]
pub struct CheckpointStats {
    pub written: AtomicU64,
    pub failed: AtomicU64,
    /// Periodic checkpoints not taken because the previous one was still being written.
    pub skipped: AtomicU64,
    /// Checkpoints handed to the writer and not yet finished.
    pub pending: AtomicU64,
    pub last_bytes: AtomicU64,
    pub last_write_ms: AtomicU64,
    /// Milliseconds the training thread spent building the newest checkpoint (copies only).
    pub last_build_ms: AtomicU64,
}

/// The writer thread: takes checkpoints from the training thread and writes them, one at a
/// time, so that the training thread never waits on the disk.
pub struct CheckpointWriter {
    tx: Option<mpsc::SyncSender<Checkpoint>>,
    thread: Option<JoinHandle<()>>,
    pub stats: Arc<CheckpointStats>,
}

/// The training thread's handle on the writer.
#[derive(Clone)]
pub struct CheckpointSender {
    tx: mpsc::SyncSender<Checkpoint>,
    pub stats: Arc<CheckpointStats>,
}

impl CheckpointSender {
    /// `true` when the writer is idle and a periodic checkpoint is worth building.
    pub fn idle(&self) -> bool {
        self.stats.pending.load(Ordering::Acquire) == 0
    }

    /// Hands a checkpoint to the writer. Blocks only while the one before is being written
    /// (the training thread asks only when [`CheckpointSender::idle`], or at the end).
    pub fn submit(&self, checkpoint: Checkpoint) {
        self.stats.pending.fetch_add(1, Ordering::AcqRel);
        if self.tx.send(checkpoint).is_err() {
            self.stats.pending.fetch_sub(1, Ordering::AcqRel);
            self.stats.failed.fetch_add(1, Ordering::Relaxed);
            tracing::error!("the checkpoint writer is gone; checkpoint not written");
        }
    }
}

impl CheckpointWriter {
    pub fn start(dir: CheckpointDir) -> std::io::Result<Self> {
        dir.remove_stale_temporaries();
        let (tx, rx) = mpsc::sync_channel::<Checkpoint>(1);
        let stats = Arc::new(CheckpointStats::default());
        let shared = stats.clone();
        let thread = std::thread::Builder::new().name("checkpoint".into()).spawn(move || {
            for checkpoint in rx {
                match dir.write(&checkpoint) {
                    Ok(w) => {
                        shared.written.fetch_add(1, Ordering::Relaxed);
                        shared.last_bytes.store(w.bytes, Ordering::Relaxed);
                        shared.last_write_ms.store((w.seconds * 1e3) as u64, Ordering::Relaxed);
                        tracing::info!(
                            path = %w.path.display(), mib = format_args!("{:.1}", w.bytes as f64 / (1 << 20) as f64),
                            seconds = format_args!("{:.2}", w.seconds),
                            training_thread_ms = shared.last_build_ms.load(Ordering::Relaxed), env_steps = checkpoint.meta.env_steps,
                            updates = checkpoint.meta.updates, "checkpoint written"
                        );
                    }
                    Err(e) => {
                        shared.failed.fetch_add(1, Ordering::Relaxed);
                        tracing::error!(
                            "cannot write checkpoint {} in {}: {e}; the earlier checkpoints are kept and the run goes on",
                            checkpoint.meta.seq,
                            dir.path().display()
                        );
                    }
                }
                shared.pending.fetch_sub(1, Ordering::AcqRel);
            }
        })?;
        Ok(Self { tx: Some(tx), thread: Some(thread), stats })
    }

    pub fn sender(&self) -> CheckpointSender {
        CheckpointSender { tx: self.tx.clone().expect("the writer is open"), stats: self.stats.clone() }
    }

    /// Waits for every checkpoint handed over to be written, then ends the thread.
    pub fn close(mut self) {
        self.tx.take();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{ChunkRecord, ReplayDims};

    const DIMS: ReplayDims = ReplayDims { k: 2, obs_dim: 3, act_dim: 1, latent_dim: 1 };

    fn replay(chunks: usize) -> ChunkReplay {
        let mut r = ChunkReplay::new(DIMS, 16).unwrap();
        for i in 0..chunks {
            let x = i as f32;
            r.push(ChunkRecord {
                states: &[x; 9],
                z: &[x],
                chunk: &[x, -x],
                rewards: &[x, 1.0],
                terminated: false,
                truncated: false,
                policy_version: i as u64,
            })
            .unwrap();
        }
        r
    }

    fn meta(seq: u64) -> CheckpointMeta {
        CheckpointMeta {
            seq,
            env: "reacher-vertical".into(),
            representation: "acr".into(),
            obs_dim: 3,
            act_dim: 1,
            k: 2,
            latent_dim: 1,
            stage1_done: true,
            env_steps: 100 * seq,
            stage1_env_steps: 40,
            stage2_env_steps: 100 * seq - 40,
            updates: 7,
            weights_version: 3,
            actor_policy_version: 2,
            representation_version: 1,
            next_eval_at: 500,
            next_repr_update_at: 200,
            eval_pending: false,
            eval_returns: vec![-1.5],
            published: vec![(1, 0), (2, 5)],
            rng_seed: [9; 32],
            rng_stream: 0,
            rng_word_pos: [123, 1],
            replay_size: 10,
            random_replay_size: 5,
            launches: 1,
            actor_restarts: 0,
            wall_s: 1.25,
            complete: false,
        }
    }

    fn checkpoint(seq: u64) -> Checkpoint {
        Checkpoint {
            meta: meta(seq),
            config: "[run]\nenv = \"reacher-vertical\"\n".into(),
            repr: Some(vec![1, 2, 3]),
            algorithm: Some(vec![4, 5]),
            d_r: replay(5),
            d: replay(3),
        }
    }

    /// A scratch folder, removed on drop.
    struct Scratch(PathBuf);
    impl Scratch {
        fn new(tag: &str) -> Self {
            let dir = std::env::temp_dir().join(format!("acr-ckpt-{tag}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }
    }
    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn replay_bytes(replay: &ChunkReplay) -> Vec<u8> {
        let mut out = Vec::new();
        replay.write_to(&mut out).unwrap();
        out
    }

    fn same(a: &Checkpoint, b: &Checkpoint) {
        assert_eq!(a.meta, b.meta);
        assert_eq!(a.config, b.config);
        assert_eq!((&a.repr, &a.algorithm), (&b.repr, &b.algorithm));
        assert_eq!(replay_bytes(&a.d_r), replay_bytes(&b.d_r));
        assert_eq!(replay_bytes(&a.d), replay_bytes(&b.d));
    }

    #[test]
    fn a_checkpoint_reads_back_as_itself() {
        let c = checkpoint(1);
        let back = Checkpoint::from_bytes(&c.to_bytes(), Path::new("x")).unwrap();
        same(&c, &back);
        // Before pre-training there is no representation or algorithm state.
        let early = Checkpoint { repr: None, algorithm: None, ..checkpoint(2) };
        same(&early, &Checkpoint::from_bytes(&early.to_bytes(), Path::new("x")).unwrap());
    }

    #[test]
    fn damaged_foreign_and_other_version_files_are_refused_by_name() {
        let path = Path::new("runs/x/checkpoints/ckpt-000001.acrck");
        let bytes = checkpoint(1).to_bytes();
        let err = |b: &[u8]| Checkpoint::from_bytes(b, path).err().expect("refused").to_string();

        let mut flipped = bytes.clone();
        flipped[bytes.len() / 3] ^= 1;
        let e = err(&flipped);
        assert!(e.contains("damaged") && e.contains("checksum") && e.contains("ckpt-000001"), "{e}");
        let e = err(&bytes[..bytes.len() / 2]);
        assert!(e.contains("damaged: truncated"), "{e}");
        assert!(err(&bytes[..10]).contains("damaged: truncated"));
        let e = err(b"[run]\nenv = \"pusher\"\n");
        assert!(e.contains("not an ACR checkpoint"), "{e}");
        assert!(err(&[]).contains("not an ACR checkpoint"));

        // An older and a newer version: refused for their version (before the checksum, which
        // an older format computed otherwise), not as damage.
        let mut old = bytes.clone();
        old[8..12].copy_from_slice(&1u32.to_le_bytes());
        let e = err(&old);
        assert!(e.contains("ckpt-000001") && e.contains("format version 1 is no longer read; this build reads version 2"), "{e}");
        assert!(e.contains("start a new run"), "{e}");
        let mut future = bytes.clone();
        future[8..12].copy_from_slice(&3u32.to_le_bytes());
        let e = err(&future);
        assert!(e.contains("format version 3 is newer than this build, which reads version 2"), "{e}");

        // A well-formed frame whose D holds an impossible record (flags 7): refused, named.
        let c = checkpoint(1);
        let mut out = Vec::new();
        let mut w = FrameWriter::new(&mut out, &CHECKPOINT_KIND).unwrap();
        w.structured(&CheckpointHead { meta: c.meta.clone(), config: c.config.clone(), has_repr: false, has_algorithm: false }).unwrap();
        c.d_r.write_sections(&mut w).unwrap();
        // D's sections by hand: the header (a tuple has the bytes of its struct), 3 records.
        let ReplayDims { k, obs_dim, act_dim, latent_dim } = DIMS;
        w.structured(&(k, obs_dim, act_dim, latent_dim, 16usize, 3usize)).unwrap();
        for width in [(k + 1) * obs_dim, latent_dim, k * act_dim, k] {
            w.f32s(&[&vec![0.0; 3 * width]]).unwrap();
        }
        w.u32s(&[&[2, 2, 2]]).unwrap();
        w.u8s(&[&[0, 1, 7]]).unwrap();
        w.u64s(&[&[0, 0, 0]]).unwrap();
        w.finish().unwrap();
        let e = err(&out);
        assert!(e.contains("ckpt-000001.acrck: damaged: D: replay buffer: a record") && e.contains("flags 7 in record 2 of D"), "{e}");
    }

    #[test]
    fn the_folder_keeps_the_newest_and_falls_back_past_a_truncated_one() {
        let scratch = Scratch::new("keep");
        let dir = CheckpointDir::new(&scratch.0, 2);
        for seq in 1..=3 {
            dir.write(&checkpoint(seq)).unwrap();
        }
        let files = dir.list().unwrap();
        let names: Vec<String> = files.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(names, ["ckpt-000002-000000000200.acrck", "ckpt-000003-000000000300.acrck"]);
        let newest = dir.load_latest().unwrap();
        assert_eq!(newest.found.unwrap().1.meta.seq, 3);
        assert!(newest.refused.is_empty());

        // Truncate the newest: it is refused, and the one before it is used.
        let bytes = std::fs::read(&files[1]).unwrap();
        std::fs::write(&files[1], &bytes[..bytes.len() - 100]).unwrap();
        let outcome = dir.load_latest().unwrap();
        assert_eq!(outcome.found.unwrap().1.meta.seq, 2);
        assert_eq!(outcome.refused.len(), 1);
        assert!(outcome.refused[0].to_string().contains("ckpt-000003"), "{}", outcome.refused[0]);

        // Nothing usable at all.
        std::fs::write(&files[0], b"garbage").unwrap();
        let outcome = dir.load_latest().unwrap();
        assert!(outcome.found.is_none());
        assert_eq!(outcome.refused.len(), 2);
    }

    #[test]
    fn a_full_disk_leaves_the_previous_checkpoint_usable_and_the_writer_going() {
        let scratch = Scratch::new("full");
        let dir = CheckpointDir::new(&scratch.0, 3);
        let writer = CheckpointWriter::start(dir.clone()).unwrap();
        let sender = writer.sender();
        sender.submit(checkpoint(1));
        while !sender.idle() {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        // The next checkpoint's temporary file is on a full device: every write gets ENOSPC.
        std::os::unix::fs::symlink("/dev/full", dir.path().join(CheckpointDir::temp_name(2))).unwrap();
        sender.submit(checkpoint(2));
        sender.submit(checkpoint(3));
        drop(sender);
        let stats = writer.stats.clone();
        writer.close();
        assert_eq!(stats.failed.load(Ordering::Relaxed), 1);
        assert_eq!(stats.written.load(Ordering::Relaxed), 2);
        // The failed write left nothing behind, and both good ones load.
        let names: Vec<String> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        assert!(!names.iter().any(|n| n.ends_with(".tmp")), "{names:?}");
        assert_eq!(dir.list().unwrap().len(), 2);
        let outcome = dir.load_latest().unwrap();
        assert_eq!(outcome.found.unwrap().1.meta.seq, 3);
    }
}
