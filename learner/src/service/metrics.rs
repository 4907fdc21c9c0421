//! `metrics.jsonl`: one JSON object per line, written by its own thread so that the training
//! thread never waits on a file. Also the plain progress line for long runs.

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;

use serde::Serialize;

use super::stage::Stage;
use super::tensorboard::EventWriter;
use crate::scalars::Mean;

/// One line of `metrics.jsonl`. Names follow cleanrl's namespacing in spirit: counters first,
/// then rates, then losses. A value with nothing to report (no update since the last line, no
/// evaluation at this line) is left out of the line; a non-finite value (a diverged loss) is
/// written as the string `"NaN"`, `"inf"` or `"-inf"` (JSON has no number for them, and
/// `null` would read as "no value"). Counters are always present.
#[derive(Debug, Clone, Default, Serialize)]
pub struct MetricsLine {
    /// Seconds since the learner started.
    pub wall_s: f64,
    /// `random` (stage 1), `pretrain`, `policy` or `evaluate`; `resume` for the first line of
    /// a resumed run (the state as restored from its checkpoint).
    pub stage: Stage,
    /// Environment steps received so far, stage 1 included.
    pub env_steps: u64,
    /// Environment steps of stage 2 (what the replay ratio is held against).
    pub stage2_env_steps: u64,
    /// TD3 updates done.
    pub updates: u64,
    /// Version of the newest weights snapshot published.
    pub policy_version: u64,
    /// The newest weights version seen in a chunk from an actor (the snapshot reached them).
    pub actor_policy_version: u64,
    /// Representation updates done (pre-training counts as the first).
    pub representation_version: u64,
    /// `(chunk, i)` samples in `D` (environment steps stored).
    pub replay_size: u64,
    /// Chunks in `D_r`.
    pub random_replay_size: u64,
    /// `updates / stage2_env_steps`.
    pub replay_ratio: f64,
    /// Mean, over the chunks received since the last line, of the updates between the weights
    /// an actor acted with and the learner's updates when the chunk arrived.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_or_text")]
    pub policy_lag: Option<f64>,
    /// Largest policy lag since the last line.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub policy_lag_max: Option<u64>,
    /// Environment steps per second since the last line.
    pub env_steps_per_s: f64,
    /// Updates per second since the last line.
    pub updates_per_s: f64,
    /// Chunks of `D` re-encoded for the critic (`acr.relabel`) since the last line.
    pub relabel_chunks: u64,
    /// Milliseconds the training thread spent relabelling (encoding, standardising) since the
    /// last line.
    pub relabel_ms: f64,
    /// Milliseconds the training thread spent since the last line in periodic representation
    /// updates (the encoder, model and decoder steps, the range pass, the undo copy).
    pub repr_update_ms: f64,
    /// … in the algorithm's updates (sampling the batch, relabelling, the update).
    pub policy_update_ms: f64,
    /// … waiting for chunks or reports while an evaluation ran.
    pub eval_wait_ms: f64,
    /// … waiting for chunks otherwise (the replay ratio reached, nothing to train on).
    pub idle_ms: f64,
    /// The named scalars of the algorithm (the means over the updates since the last line
    /// that reported each: TD3's `losses/critic`, `losses/actor`, `losses/q1_mean`) and of the
    /// representation's newest update (ACR's `losses/repr_encoder`, …), each at the top level
    /// of the line under its key.
    #[serde(flatten)]
    pub losses: Losses,
    /// The range's half-width `b` in use.
    pub b: f64,
    /// `β` of the periodic update's mix.
    pub beta: f64,
    /// Mean undiscounted return of the training episodes that ended since the last line.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_or_text")]
    pub episodic_return: Option<f64>,
    /// Training episodes that ended since the last line.
    pub episodes: u64,
    /// Mean return of the evaluation that finished at this line (`schedule.eval_episodes`
    /// episodes, no exploration noise), and its standard deviation.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_or_text")]
    pub eval_return: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_or_text")]
    pub eval_return_std: Option<f64>,
    /// Messages rejected by validation so far (all reasons).
    pub rejected_messages: u64,
    /// Actor processes alive.
    pub actors_alive: u64,
    /// Restarts of local actor processes so far over the run (resumes included).
    pub actor_restarts: u64,
    /// Checkpoints written, and writes that failed, by this learner process.
    pub checkpoints_written: u64,
    pub checkpoint_failures: u64,
    /// Earlier lines of this learner process that could not be written (a full disk, an I/O
    /// error): the run goes on, each failure is logged, and this counts them.
    pub metrics_write_failures: u64,
    /// Steps the divergence guard refused by this learner process (`service::guard`): TD3
    /// steps with a non-finite loss or gradient (not applied), representation updates undone,
    /// snapshots not published.
    pub nonfinite_refused: u64,
}

/// The named scalars of a line ([`crate::scalars::Mean`]), written as one JSON member each:
/// the value as [`finite_or_text`] writes it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Losses(pub Vec<Mean>);

impl Serialize for Losses {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        struct Value(f64);
        impl Serialize for Value {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                finite_or_text(&Some(self.0), s)
            }
        }
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for m in &self.0 {
            map.serialize_entry(m.key, &Value(m.value))?;
        }
        map.end()
    }
}

/// The scalars of one metrics line under cleanrl's tags (values absent from the line are
/// left out): `charts/episodic_return`, `charts/eval_return`, `charts/eval_return_std`,
/// `charts/SPS` (env steps per second), `charts/updates_per_s`, `charts/replay_ratio`,
/// `charts/policy_lag`, `charts/policy_lag_max`, `charts/b`, `charts/beta`,
/// `charts/replay_size`, then the line's named scalars under the tags they carry (TD3's
/// `losses/qf_loss` for both critics' loss, Eq. 5, `losses/actor_loss`, `losses/qf1_values` for
/// the mean `Q_1`; ACR's `losses/repr_encoder`, `losses/repr_transition`, `losses/repr_reward`,
/// `losses/repr_decoder`).
pub fn scalars(line: &MetricsLine) -> Vec<(&'static str, f32)> {
    let mut out = Vec::new();
    let mut put = |tag: &'static str, v: Option<f64>| {
        if let Some(v) = v {
            out.push((tag, v as f32));
        }
    };
    put("charts/episodic_return", line.episodic_return);
    put("charts/eval_return", line.eval_return);
    put("charts/eval_return_std", line.eval_return_std);
    put("charts/SPS", Some(line.env_steps_per_s));
    put("charts/updates_per_s", Some(line.updates_per_s));
    put("charts/replay_ratio", Some(line.replay_ratio));
    put("charts/policy_lag", line.policy_lag);
    put("charts/policy_lag_max", line.policy_lag_max.map(|v| v as f64));
    put("charts/b", Some(line.b));
    put("charts/beta", Some(line.beta));
    put("charts/replay_size", Some(line.replay_size as f64));
    for m in &line.losses.0 {
        put(m.tag, Some(m.value));
    }
    out
}

/// An optional float as a JSON number, or as `"NaN"`, `"inf"`, `"-inf"` when it is not finite.
fn finite_or_text<S: serde::Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(x) if x.is_finite() => s.serialize_f64(*x),
        Some(x) if x.is_nan() => s.serialize_str("NaN"),
        Some(x) if *x > 0.0 => s.serialize_str("inf"),
        Some(_) => s.serialize_str("-inf"),
        None => s.serialize_none(),
    }
}

/// Writes metric lines to `metrics.jsonl` from its own thread. A line that cannot be written
/// (a full disk, an I/O error) is counted, logged and cut back out of the file, so the file
/// holds whole lines only; the run goes on, and the next lines carry the count
/// ([`MetricsLine::metrics_write_failures`]).
pub struct MetricsWriter {
    tx: Option<mpsc::Sender<MetricsLine>>,
    thread: Option<JoinHandle<std::io::Result<()>>>,
    failures: Arc<AtomicU64>,
}

impl MetricsWriter {
    /// Opens `path` for appending (a resumed run adds to its metrics, it never overwrites them).
    /// Each line is also summarised on stderr (a bar when it is a terminal, else a line) and, with `tensorboard`, its
    /// values are written as scalars to a new event file in that folder
    /// ([`super::tensorboard`]). TensorBoard is best effort: an event file that cannot be
    /// made or written is logged once and left, and the run goes on.
    pub fn open(path: &Path, total_env_steps: u64, tensorboard: Option<&Path>) -> std::io::Result<Self> {
        let mut file = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
        let mut tb = tensorboard.and_then(|dir| match EventWriter::create(dir) {
            Ok(w) => Some(w),
            Err(error) => {
                tracing::error!(%error, dir = %dir.display(), "cannot create a TensorBoard event file; the run goes on without one");
                None
            }
        });
        let (tx, rx) = mpsc::channel::<MetricsLine>();
        let failures = Arc::new(AtomicU64::new(0));
        let counter = failures.clone();
        let thread = std::thread::Builder::new().name("metrics".into()).spawn(move || {
            let mut last_eval = None;
            let mut eta = Eta::default();
            let progress = ProgressOut::new(total_env_steps);
            let mut bytes = Vec::new();
            for mut line in rx {
                line.metrics_write_failures = counter.load(Ordering::Relaxed);
                bytes.clear();
                serde_json::to_writer(&mut bytes, &line).map_err(std::io::Error::other)?;
                bytes.push(b'\n');
                // One write per line, flushed at once, so a person can `tail -f` the run.
                if let Err(error) = append_whole(&mut file, &bytes) {
                    let n = counter.fetch_add(1, Ordering::Relaxed) + 1;
                    tracing::error!(%error, failures = n, "cannot write a metrics.jsonl line; the run goes on");
                }
                if let Some(w) = &mut tb {
                    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
                    if let Err(error) = w.scalars(line.env_steps as i64, now.as_secs_f64(), &scalars(&line)) {
                        tracing::error!(%error, file = %w.path().display(), "cannot write TensorBoard events; the run goes on without them");
                        tb = None;
                    }
                }
                last_eval = line.eval_return.or(last_eval);
                let left_s = eta.update(&line, total_env_steps);
                progress.show(&line, total_env_steps, last_eval, left_s);
            }
            progress.finish();
            // Not fatal either: what was written stays, and the failure is counted.
            if let Err(error) = file.sync_all() {
                let n = counter.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::error!(%error, failures = n, "cannot sync metrics.jsonl at the end");
            }
            Ok(())
        })?;
        Ok(Self { tx: Some(tx), thread: Some(thread), failures })
    }

    /// A sender for the training thread.
    pub fn sender(&self) -> mpsc::Sender<MetricsLine> {
        self.tx.clone().expect("the writer is open")
    }

    /// Writes that failed so far.
    pub fn failures(&self) -> u64 {
        self.failures.load(Ordering::Relaxed)
    }

    /// Flushes and closes the file once every sender is gone; returns the writes that failed
    /// (lines, and the final sync).
    pub fn close(mut self) -> std::io::Result<u64> {
        self.tx.take();
        let result = match self.thread.take() {
            Some(thread) => thread.join().unwrap_or_else(|_| Err(std::io::Error::other("metrics thread panicked"))),
            None => Ok(()),
        };
        result.map(|()| self.failures())
    }
}

/// Appends `bytes` in one `write_all`; on failure cuts the file back to its length before, so
/// that no torn line stays (where the file can be cut: a device such as `/dev/full` cannot).
fn append_whole(file: &mut std::fs::File, bytes: &[u8]) -> std::io::Result<()> {
    let before = file.metadata()?.len();
    file.write_all(bytes).inspect_err(|_| {
        let _ = file.set_len(before);
    })
}

/// The time a run has left, from a smoothed rate of stage 2 (where every step left is):
/// stage-2 env steps per wall second between consecutive metrics lines, averaged
/// exponentially over [`Eta::TAU_S`] seconds of wall time. Evaluations and representation
/// updates are in those seconds (steps do not advance while they run), so the rate is what
/// the rest of the run will see; stage 1's fast random steps and pre-training are not (they
/// are over by then). `None` until stage 2 has run for two lines.
#[derive(Debug, Clone, Default)]
pub struct Eta {
    last: Option<(f64, u64)>,
    rate: Option<f64>,
}

impl Eta {
    /// The averaging time constant, in wall seconds.
    pub const TAU_S: f64 = 60.0;

    /// Takes one metrics line; returns the seconds left, if known.
    pub fn update(&mut self, line: &MetricsLine, total_env_steps: u64) -> Option<f64> {
        if line.stage2_env_steps > 0 && line.stage != Stage::Resume {
            if let Some((t0, s0)) = self.last {
                let dt = line.wall_s - t0;
                if dt > 0.0 && line.stage2_env_steps >= s0 {
                    let r = (line.stage2_env_steps - s0) as f64 / dt;
                    let alpha = 1.0 - (-dt / Self::TAU_S).exp();
                    self.rate = Some(self.rate.map_or(r, |old| old + alpha * (r - old)));
                }
            }
            self.last = Some((line.wall_s, line.stage2_env_steps));
        }
        let left = total_env_steps.saturating_sub(line.env_steps) as f64;
        match self.rate {
            _ if left == 0.0 => Some(0.0),
            Some(r) if r > 0.0 => Some(left / r),
            _ => None,
        }
    }
}

/// `1h02m`, `3m05s`, `42s`.
fn duration_text(seconds: f64) -> String {
    let s = seconds.round() as u64;
    match (s / 3600, (s % 3600) / 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, m, sec) => format!("{m}m{sec:02}s"),
        (h, m, _) => format!("{h}h{m:02}m"),
    }
}

/// The progress line for long runs: steps, evaluation return, throughput, time left.
pub fn progress_line(line: &MetricsLine, total_env_steps: u64, last_eval: Option<f64>, left_s: Option<f64>) -> String {
    let done = line.env_steps.min(total_env_steps) as f64 / total_env_steps.max(1) as f64;
    format!("[{:>5.1}%] {}", 100.0 * done, progress_message(line, total_env_steps, last_eval, left_s))
}

/// The progress line without its percentage (the bar's message).
fn progress_message(line: &MetricsLine, total_env_steps: u64, last_eval: Option<f64>, left_s: Option<f64>) -> String {
    let eval = last_eval.map_or_else(|| "-".to_string(), |r| format!("{r:.2}"));
    let ret = line.episodic_return.map_or_else(|| "-".to_string(), |r| format!("{r:.2}"));
    format!(
        "{} steps {}/{} | updates {} | eval {} | return {} | {:.0} steps/s {:.0} upd/s | lag {} | left {}",
        line.stage,
        line.env_steps,
        total_env_steps,
        line.updates,
        eval,
        ret,
        line.env_steps_per_s,
        line.updates_per_s,
        line.policy_lag.map_or_else(|| "-".to_string(), |l| format!("{l:.1}")),
        left_s.map_or_else(|| "?".to_string(), duration_text),
    )
}

/// Where the progress goes: a bar (indicatif) redrawn in place when stderr is a terminal, one
/// line per metrics line otherwise (logs, CI, `2> file`).
enum ProgressOut {
    Bar(indicatif::ProgressBar),
    Lines,
}

impl ProgressOut {
    fn new(total_env_steps: u64) -> Self {
        use std::io::IsTerminal;
        if !std::io::stderr().is_terminal() {
            return Self::Lines;
        }
        let bar = indicatif::ProgressBar::new(total_env_steps);
        let style = indicatif::ProgressStyle::with_template("{bar:30} {percent:>3}% {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        bar.set_style(style);
        Self::Bar(bar)
    }

    fn show(&self, line: &MetricsLine, total_env_steps: u64, last_eval: Option<f64>, left_s: Option<f64>) {
        match self {
            Self::Bar(bar) => {
                bar.set_position(line.env_steps.min(total_env_steps));
                bar.set_message(progress_message(line, total_env_steps, last_eval, left_s));
            }
            Self::Lines => eprintln!("{}", progress_line(line, total_env_steps, last_eval, left_s)),
        }
    }

    fn finish(&self) {
        if let Self::Bar(bar) = self {
            bar.abandon();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_that_cannot_be_written_are_counted_and_the_writer_goes_on() {
        // Every write to /dev/full fails with ENOSPC, as on a full disk.
        let full = Path::new("/dev/full");
        if !full.exists() {
            eprintln!("skipped: no /dev/full");
            return;
        }
        let writer = MetricsWriter::open(full, 100, None).unwrap();
        let tx = writer.sender();
        for _ in 0..3 {
            tx.send(MetricsLine::default()).unwrap();
        }
        drop(tx);
        // Three lines and the final sync.
        assert_eq!(writer.close().unwrap(), 4);

        // A writable file gets whole lines, each with the failures before it.
        let path = std::env::temp_dir().join(format!("acr-metrics-{}.jsonl", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let writer = MetricsWriter::open(&path, 100, None).unwrap();
        writer.sender().send(MetricsLine { env_steps: 7, ..MetricsLine::default() }).unwrap();
        assert_eq!(writer.close().unwrap(), 0);
        let text = std::fs::read_to_string(&path).unwrap();
        let line: serde_json::Value = serde_json::from_str(text.trim_end()).unwrap();
        assert_eq!(line["env_steps"], 7);
        assert_eq!(line["metrics_write_failures"], 0);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn absent_values_are_left_out_and_non_finite_ones_are_spelled_out() {
        let line = MetricsLine {
            losses: Losses(vec![
                Mean { key: "losses/critic", tag: "losses/qf_loss", value: f64::NAN },
                Mean { key: "losses/actor", tag: "losses/actor_loss", value: f64::INFINITY },
                Mean { key: "losses/q1_mean", tag: "losses/qf1_values", value: f64::NEG_INFINITY },
                Mean { key: "losses/repr_encoder", tag: "losses/repr_encoder", value: 0.25 },
            ]),
            policy_lag_max: Some(3),
            ..MetricsLine::default()
        };
        let v: serde_json::Value = serde_json::to_value(&line).unwrap();
        let o = v.as_object().unwrap();
        assert_eq!(o["losses/critic"], "NaN");
        assert_eq!(o["losses/actor"], "inf");
        assert_eq!(o["losses/q1_mean"], "-inf");
        assert_eq!(o["losses/repr_encoder"], 0.25);
        assert_eq!(o["policy_lag_max"], 3);
        for absent in ["eval_return", "eval_return_std", "episodic_return", "policy_lag", "losses/repr_decoder"] {
            assert!(!o.contains_key(absent), "{absent} is written though absent");
        }
        assert!(o.values().all(|x| !x.is_null()), "no null in {v}");
        // The counters stay, zero or not.
        for counter in ["env_steps", "updates", "replay_size", "rejected_messages", "metrics_write_failures", "nonfinite_refused", "episodes"] {
            assert_eq!(o[counter], 0, "{counter}");
        }
    }

    #[test]
    fn time_left_follows_stage_2_and_evaluations_do_not_make_it_jump() {
        let total = 100_000;
        let mut eta = Eta::default();
        let line = |wall_s: f64, stage: Stage, env_steps: u64, stage2: u64| MetricsLine {
            wall_s,
            stage,
            env_steps,
            stage2_env_steps: stage2,
            ..MetricsLine::default()
        };
        // Stage 1: 5000 random steps in 2 s, then pre-training: nothing known yet.
        assert_eq!(eta.update(&line(1.0, Stage::Random, 2500, 0), total), None);
        assert_eq!(eta.update(&line(2.0, Stage::Random, 5000, 0), total), None);
        assert_eq!(eta.update(&line(8.0, Stage::Pretrain, 5000, 0), total), None);
        // Stage 2 at 100 steps/s, a line every 5 s.
        let mut t = 8.0;
        let mut s2 = 0;
        let mut left = None;
        for _ in 0..20 {
            t += 5.0;
            s2 += 500;
            left = eta.update(&line(t, Stage::Policy, 5000 + s2, s2), total);
        }
        let steady = left.unwrap();
        let want = (total - 5000 - s2) as f64 / 100.0;
        assert!((steady - want).abs() < 1e-6 * want, "{steady} vs {want}");
        // A 10 s evaluation (no steps): the estimate grows by the evaluation's share, no more.
        t += 10.0;
        let during = eta.update(&line(t, Stage::Evaluate, 5000 + s2, s2), total).unwrap();
        assert!(during > steady && during < 1.25 * steady, "{during} after {steady}");
        // And the end is 0 s.
        assert_eq!(eta.update(&line(t + 1.0, Stage::Policy, total, total - 5000), total), Some(0.0));
        assert_eq!(duration_text(3725.0), "1h02m");
        assert_eq!(duration_text(185.0), "3m05s");
        assert_eq!(duration_text(42.4), "42s");
    }
}
