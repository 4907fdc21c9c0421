//! Checkpoints: the whole state of a run in one file, written atomically by its own thread.
//!
//! A checkpoint holds the run's counters and schedule (`env_steps`, `updates`, the weights and
//! representation versions, the evaluation and representation-update schedule, the stage),
//! the training thread's RNG, the representation's training state
//! ([`crate::repr::Representation::state_to_bytes`]), TD3's ([`crate::td3::Td3State::to_bytes`]:
//! networks, targets, Adam moments, its RNG), both replay buffers (`D_r`, `D`, in their own
//! checksummed format) and the resolved config.
//!
//! # File format (version 1, little-endian)
//! `b"ACRCKPT\0"`, `u32` format version, then five length-prefixed (`u64`) parts: the
//! [`CheckpointMeta`] as JSON, the resolved config as TOML, the representation state and the
//! TD3 state (each after a `u8` presence flag: a checkpoint taken before pre-training has
//! neither), `D_r` and `D`; then a `u64` FNV-1a checksum of every byte before it. The
//! checksum, magic and version are checked before any part is parsed; each part has its own
//! checks on top.
//!
//! # Files
//! `runs/<name>/checkpoints/ckpt-<seq>-<env_steps>.acrck`, `seq` counting up over the run
//! (resumes included). Written as `.ckpt-<seq>.tmp`, `fsync`ed, renamed, and the folder
//! `fsync`ed; then all but the newest `checkpoint.keep` are removed. A failed write (a full
//! disk) removes its temporary file and leaves the earlier checkpoints as they were.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::replay::{ChunkReplay, ReplayError};

const MAGIC: [u8; 8] = *b"ACRCKPT\0";
/// The checkpoint format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Longest meta or config part accepted (a damaged length must not allocate gigabytes).
const MAX_TEXT_PART: u64 = 64 << 20;

/// Why a checkpoint cannot be used. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint {path}: cannot read it")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("checkpoint {path}: not an ACR checkpoint (expected the magic {expected:?}, found {found})")]
    Foreign { path: PathBuf, expected: String, found: String },
    #[error("checkpoint {path}: format version {found}, but this learner reads version {expected}")]
    Version { path: PathBuf, expected: u32, found: u32 },
    #[error("checkpoint {path}: damaged: {what}")]
    Damaged { path: PathBuf, what: String },
}

/// The run's counters and schedule at the checkpoint (the first part of the file, as JSON).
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
    /// Stage 1 (collection and pre-training) is over. When false, the representation and TD3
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
    pub td3: Option<Vec<u8>>,
    pub d_r: ChunkReplay,
    pub d: ChunkReplay,
}

/// 64-bit FNV-1a, streaming.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn update(&mut self, bytes: &[u8]) {
        let mut h = self.0;
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        self.0 = h;
    }
}

fn replay_bytes(replay: &ChunkReplay) -> Vec<u8> {
    let mut out = Vec::new();
    replay.write_to(&mut out).expect("writing to memory cannot fail");
    out
}

impl Checkpoint {
    /// The file's bytes (see the module docs).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        let part = |out: &mut Vec<u8>, bytes: &[u8]| {
            out.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
            out.extend_from_slice(bytes);
        };
        part(&mut out, &serde_json::to_vec(&self.meta).expect("the meta always serialises"));
        part(&mut out, self.config.as_bytes());
        for optional in [&self.repr, &self.td3] {
            match optional {
                Some(bytes) => {
                    out.push(1);
                    part(&mut out, bytes);
                }
                None => out.push(0),
            }
        }
        part(&mut out, &replay_bytes(&self.d_r));
        part(&mut out, &replay_bytes(&self.d));
        let mut h = Fnv::new();
        h.update(&out);
        out.extend_from_slice(&h.0.to_le_bytes());
        out
    }

    /// Parses a checkpoint file's bytes; `path` names it in errors. Nothing is half-read: any
    /// damage is an error.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, CheckpointError> {
        let damaged = |what: String| CheckpointError::Damaged { path: path.to_path_buf(), what };
        if bytes.len() < 8 || bytes[..8] != MAGIC {
            let found = bytes.get(..8).map_or_else(|| format!("a {}-byte file", bytes.len()), |m| format!("{m:?}"));
            return Err(CheckpointError::Foreign {
                path: path.to_path_buf(),
                expected: String::from_utf8_lossy(&MAGIC[..7]).into_owned(),
                found,
            });
        }
        if bytes.len() < 20 {
            return Err(damaged(format!("truncated: {} bytes", bytes.len())));
        }
        let body = &bytes[..bytes.len() - 8];
        let stored = u64::from_le_bytes(bytes[bytes.len() - 8..].try_into().expect("8 bytes"));
        let mut h = Fnv::new();
        h.update(body);
        if h.0 != stored {
            return Err(damaged(format!(
                "checksum mismatch: stored {stored:#018x}, computed {:#018x} (truncated or corrupted; {} bytes)",
                h.0,
                bytes.len()
            )));
        }
        let version = u32::from_le_bytes(body[8..12].try_into().expect("4 bytes"));
        if version != FORMAT_VERSION {
            return Err(CheckpointError::Version { path: path.to_path_buf(), expected: FORMAT_VERSION, found: version });
        }
        let mut c = Cursor { body, at: 12, path };
        let meta_bytes = c.part("meta")?;
        if meta_bytes.len() as u64 > MAX_TEXT_PART {
            return Err(damaged("meta part too long".into()));
        }
        let meta: CheckpointMeta =
            serde_json::from_slice(meta_bytes).map_err(|e| damaged(format!("meta: {e}")))?;
        let config = String::from_utf8(c.part("config")?.to_vec()).map_err(|e| damaged(format!("config: {e}")))?;
        let repr = c.optional("representation state")?;
        let td3 = c.optional("TD3 state")?;
        let read_replay = |bytes: &[u8], what: &str| {
            ChunkReplay::read_from(bytes).map_err(|e: ReplayError| damaged(format!("{what}: {e}")))
        };
        let d_r = read_replay(c.part("D_r")?, "D_r")?;
        let d = read_replay(c.part("D")?, "D")?;
        if c.at != body.len() {
            return Err(damaged(format!("{} bytes after the last part", body.len() - c.at)));
        }
        Ok(Self { meta, config, repr, td3, d_r, d })
    }
}

/// Reads the parts front to back; running out of bytes is an error.
struct Cursor<'a> {
    body: &'a [u8],
    at: usize,
    path: &'a Path,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: u64, what: &str) -> Result<&'a [u8], CheckpointError> {
        let left = (self.body.len() - self.at) as u64;
        if left < n {
            return Err(CheckpointError::Damaged {
                path: self.path.to_path_buf(),
                what: format!("{what}: {n} bytes expected, {left} left"),
            });
        }
        let out = &self.body[self.at..self.at + n as usize];
        self.at += n as usize;
        Ok(out)
    }

    fn part(&mut self, what: &str) -> Result<&'a [u8], CheckpointError> {
        let n = u64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes"));
        self.take(n, what)
    }

    fn optional(&mut self, what: &str) -> Result<Option<Vec<u8>>, CheckpointError> {
        match self.take(1, what)?[0] {
            0 => Ok(None),
            1 => Ok(Some(self.part(what)?.to_vec())),
            other => Err(CheckpointError::Damaged {
                path: self.path.to_path_buf(),
                what: format!("{what}: presence flag {other}, expected 0 or 1"),
            }),
        }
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
        let bytes = checkpoint.to_bytes();
        let temp = self.dir.join(Self::temp_name(checkpoint.meta.seq));
        let path = self.dir.join(Self::file_name(&checkpoint.meta));
        let result = (|| {
            let mut file = std::fs::File::create(&temp)?;
            file.write_all(&bytes)?;
            file.sync_all()?;
            drop(file);
            std::fs::rename(&temp, &path)?;
            std::fs::File::open(&self.dir)?.sync_all()
        })();
        if let Err(e) = result {
            let _ = std::fs::remove_file(&temp);
            return Err(e);
        }
        self.prune()?;
        Ok(Written { path, bytes: bytes.len() as u64, seconds: started.elapsed().as_secs_f64() })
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
            let loaded = std::fs::read(&path)
                .map_err(|source| CheckpointError::Read { path: path.clone(), source })
                .and_then(|bytes| Checkpoint::from_bytes(&bytes, &path));
            match loaded {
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
            td3: Some(vec![4, 5]),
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

    fn same(a: &Checkpoint, b: &Checkpoint) {
        assert_eq!(a.meta, b.meta);
        assert_eq!(a.config, b.config);
        assert_eq!((&a.repr, &a.td3), (&b.repr, &b.td3));
        assert_eq!(replay_bytes(&a.d_r), replay_bytes(&b.d_r));
        assert_eq!(replay_bytes(&a.d), replay_bytes(&b.d));
    }

    #[test]
    fn a_checkpoint_reads_back_as_itself() {
        let c = checkpoint(1);
        let back = Checkpoint::from_bytes(&c.to_bytes(), Path::new("x")).unwrap();
        same(&c, &back);
        // Before pre-training there is no representation or TD3 state.
        let early = Checkpoint { repr: None, td3: None, ..checkpoint(2) };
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
        assert!(e.contains("damaged"), "{e}");
        assert!(err(&bytes[..10]).contains("damaged"));
        let e = err(b"[run]\nenv = \"pusher\"\n");
        assert!(e.contains("not an ACR checkpoint"), "{e}");
        assert!(err(&[]).contains("not an ACR checkpoint"));

        // A future version, with a valid checksum: refused for its version, not as damage.
        let mut future = bytes[..bytes.len() - 8].to_vec();
        future[8..12].copy_from_slice(&2u32.to_le_bytes());
        let mut h = Fnv::new();
        h.update(&future);
        future.extend_from_slice(&h.0.to_le_bytes());
        let e = err(&future);
        assert!(e.contains("format version 2") && e.contains("reads version 1"), "{e}");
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
