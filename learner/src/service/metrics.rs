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

/// One line of `metrics.jsonl`: counters first, then rates, then losses, each under its one
/// name ([`FIELDS`], the named scalars; `docs/metrics.md`). A value with nothing to report (no update since the last line, no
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
    /// Environment steps per second since the last line (cleanrl's `SPS`).
    #[serde(rename = "SPS")]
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
    /// that reported each: TD3's `losses/qf_loss`, `losses/actor_loss`, `losses/qf1_values`) and of the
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

/// The TensorBoard scalars of one metrics line: every number the line holds, under its own
/// name, the ones without a group in `charts/` (`SPS` is `charts/SPS`, `losses/qf_loss` stays
/// itself), at the step `env_steps`. The one vocabulary: [`FIELDS`], `docs/metrics.md`.
pub fn scalars(line: &MetricsLine) -> Vec<(String, f32)> {
    let Ok(serde_json::Value::Object(members)) = serde_json::to_value(line) else { return Vec::new() };
    members
        .iter()
        .filter(|(name, _)| name.as_str() != "env_steps")
        .filter_map(|(name, v)| {
            let x = v.as_f64().or_else(|| match v.as_str()? {
                "NaN" => Some(f64::NAN),
                "inf" => Some(f64::INFINITY),
                "-inf" => Some(f64::NEG_INFINITY),
                _ => None,
            })?;
            Some((tensorboard_tag(name), x as f32))
        })
        .collect()
}

/// A metrics field's TensorBoard tag: the name itself when it has a group (`losses/qf_loss`),
/// else under `charts/` (`charts/SPS`).
pub fn tensorboard_tag(name: &str) -> String {
    if name.contains('/') { name.to_string() } else { format!("charts/{name}") }
}

/// Every field of a `metrics.jsonl` line that is not an algorithm's or a representation's
/// named scalar, and what it is: the metrics table (`docs/metrics.md`, [`table_markdown`]).
/// A test holds it to the line as serialised.
pub const FIELDS: &[(&str, &str)] = &[
    ("wall_s", "seconds since the learner process started"),
    ("stage", "`random` (stage 1), `pretrain`, `policy`, `evaluate`; `resume` for the first line of a resumed run (text, not in TensorBoard)"),
    ("env_steps", "environment steps received so far, stage 1 included (TensorBoard's step)"),
    ("stage2_env_steps", "environment steps of stage 2, what the replay ratio is held against"),
    ("updates", "policy updates done"),
    ("policy_version", "version of the newest weights snapshot published"),
    ("actor_policy_version", "the newest weights version seen in a chunk from an actor"),
    ("representation_version", "representation updates done (pre-training counts as the first)"),
    ("replay_size", "`(chunk, i)` samples in `D` (environment steps stored)"),
    ("random_replay_size", "chunks in `D_r`"),
    ("replay_ratio", "`updates / stage2_env_steps`"),
    ("policy_lag", "mean over the interval's chunks of the updates between the weights an actor acted with and the learner's when the chunk arrived"),
    ("policy_lag_max", "largest policy lag of the interval"),
    ("SPS", "environment steps per second over the interval (cleanrl's name)"),
    ("updates_per_s", "policy updates per second over the interval"),
    ("relabel_chunks", "chunks of `D` re-encoded for the critic (`acr.relabel`) in the interval"),
    ("relabel_ms", "milliseconds the training thread spent relabelling in the interval"),
    ("repr_update_ms", "… in periodic representation updates (the encoder, model and decoder steps, the range pass)"),
    ("policy_update_ms", "… in the algorithm's updates (sampling the batch, relabelling, the update)"),
    ("eval_wait_ms", "… waiting for chunks or reports while an evaluation ran"),
    ("idle_ms", "… waiting for chunks otherwise (the replay ratio reached, nothing to train on)"),
    ("b", "the range's half-width `b` in use"),
    ("beta", "`β` of the periodic update's mix"),
    ("episodic_return", "mean undiscounted return of the training episodes that ended in the interval (cleanrl's name)"),
    ("episodes", "training episodes that ended in the interval"),
    ("eval_return", "mean return of the evaluation that finished at this line (`schedule.eval_episodes` episodes, no exploration noise)"),
    ("eval_return_std", "its standard deviation over the episodes"),
    ("rejected_messages", "messages rejected by validation so far, all reasons"),
    ("actors_alive", "actor processes alive"),
    ("actor_restarts", "restarts of local actor processes over the run, resumes included"),
    ("checkpoints_written", "checkpoints written by this learner process"),
    ("checkpoint_failures", "checkpoint writes that failed in this learner process"),
    ("metrics_write_failures", "earlier lines of this learner process that could not be written"),
    ("nonfinite_refused", "steps the divergence guard refused in this learner process (non-finite loss or gradient; updates undone; snapshots not published)"),
];

/// Names a `metrics.jsonl` field had before the one vocabulary, and its name now: what
/// readers of older run folders (`acr-grid report`, `plot`) translate.
pub const RENAMED: &[(&str, &str)] = &[
    ("env_steps_per_s", "SPS"),
    ("losses/critic", "losses/qf_loss"),
    ("losses/actor", "losses/actor_loss"),
    ("losses/q1_mean", "losses/qf1_values"),
];

/// Every algorithm's and representation's named scalars with their meanings (the table's rows
/// after [`FIELDS`]).
fn named_scalars() -> Vec<(&'static str, String)> {
    let mut rows = crate::algo::scalars();
    rows.extend(crate::repr::ReprMetrics::SCALARS.iter().map(|&(name, meaning)| (name, meaning.to_string())));
    rows
}

/// The metrics table: every field of the line, then every algorithm's and representation's
/// named scalars, each with its TensorBoard tag and meaning (`docs/metrics.md` is this).
pub fn table_markdown() -> String {
    use std::fmt::Write as _;
    let mut md = String::from(
        "# The metrics vocabulary\n\n\
         Generated from `learner/src/service/metrics.rs` (`FIELDS`), the algorithms' `SCALARS` (`algo::scalars`) and\n\
         `learner/src/repr/mod.rs`'s by `ACR_BLESS=1 cargo test -p learner --lib metrics_table`;\n\
         a test fails when it differs from the code. One name per quantity: the key in `metrics.jsonl`,\n\
         the TensorBoard tag (a name without a group goes under `charts/`) and the `--metric` of\n\
         `acr-grid plot` are the same, cleanrl's where cleanrl has one (`SPS`, `episodic_return`,\n\
         `losses/qf_loss`, `losses/actor_loss`, `losses/qf1_values`). A value with nothing to report\n\
         (no update in the interval, no evaluation at this line) is left out of the line; a\n\
         non-finite one is the text `\"NaN\"`, `\"inf\"` or `\"-inf\"`.\n\n\
         | name | TensorBoard | meaning |\n|---|---|---|\n",
    );
    let rows = FIELDS.iter().map(|&(name, meaning)| (name, meaning.to_string())).chain(named_scalars());
    for (name, meaning) in rows {
        let tag = if name == "stage" { "–".to_string() } else if name == "env_steps" { "(the step)".to_string() } else { format!("`{}`", tensorboard_tag(name)) };
        let _ = writeln!(md, "| `{name}` | {tag} | {meaning} |");
    }
    md.push_str("\nRenamed on 2026-12-24 (older run folders are read under the new names): ");
    let renamed: Vec<String> = RENAMED.iter().map(|(old, new)| format!("`{old}` → `{new}`")).collect();
    md.push_str(&renamed.join(", "));
    md.push_str(".\n");
    md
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
                progress.show(&line, total_env_steps, last_eval, left_s, eta.shown_rates());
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
    /// The shown rates: env steps and updates per second, averaged the same way over every
    /// stage (the line's own rates swing between its intervals: a replay-ratio hold is all
    /// updates, the next interval all steps).
    shown: Option<(f64, f64, f64)>,
}

impl Eta {
    /// The averaging time constant, in wall seconds.
    pub const TAU_S: f64 = 60.0;

    /// The time constant of the shown rates, in wall seconds.
    pub const SHOWN_TAU_S: f64 = 30.0;

    /// Env steps and updates per second as the progress line shows them: the lines' rates
    /// averaged exponentially over [`Self::SHOWN_TAU_S`] of wall time (the first line's as
    /// they are; a resumed run's first line starts over).
    pub fn shown_rates(&self) -> (f64, f64) {
        self.shown.map_or((0.0, 0.0), |(_, s, u)| (s, u))
    }

    /// Takes one metrics line; returns the seconds left, if known.
    pub fn update(&mut self, line: &MetricsLine, total_env_steps: u64) -> Option<f64> {
        self.shown = match self.shown {
            Some((t0, s, u)) if line.stage != Stage::Resume && line.wall_s > t0 => {
                let alpha = 1.0 - (-(line.wall_s - t0) / Self::SHOWN_TAU_S).exp();
                Some((line.wall_s, s + alpha * (line.env_steps_per_s - s), u + alpha * (line.updates_per_s - u)))
            }
            Some(kept) if line.stage != Stage::Resume => Some(kept),
            _ => Some((line.wall_s, line.env_steps_per_s, line.updates_per_s)),
        };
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

/// The progress line for long runs: steps, evaluation return, throughput (`rates`: env steps
/// and updates per second, smoothed by [`Eta::shown_rates`]), actors, time left.
pub fn progress_line(line: &MetricsLine, total_env_steps: u64, last_eval: Option<f64>, left_s: Option<f64>, rates: (f64, f64)) -> String {
    let done = line.env_steps.min(total_env_steps) as f64 / total_env_steps.max(1) as f64;
    format!("[{:>5.1}%] {}", 100.0 * done, progress_message(line, total_env_steps, last_eval, left_s, rates))
}

/// The progress line without its percentage (the bar's message).
fn progress_message(line: &MetricsLine, total_env_steps: u64, last_eval: Option<f64>, left_s: Option<f64>, rates: (f64, f64)) -> String {
    let eval = last_eval.map_or_else(|| "-".to_string(), |r| format!("{r:.2}"));
    let ret = line.episodic_return.map_or_else(|| "-".to_string(), |r| format!("{r:.2}"));
    // At the budget the time left is nothing, whatever the rate said.
    let left = if line.env_steps >= total_env_steps { Some(0.0) } else { left_s };
    format!(
        "{} steps {}/{} | updates {} | eval {} | return {} | {:.0} steps/s {:.0} upd/s | actors {} | lag {} | left {}",
        line.stage,
        line.env_steps,
        total_env_steps,
        line.updates,
        eval,
        ret,
        rates.0,
        rates.1,
        line.actors_alive,
        line.policy_lag.map_or_else(|| "-".to_string(), |l| format!("{l:.1}")),
        left.map_or_else(|| "?".to_string(), duration_text),
    )
}

/// The progress bar while one is drawn on the terminal: every other writer of stderr goes
/// through [`write_stderr`], which lifts the bar for the write, so that a log line never lands
/// inside the bar's line.
static BAR: std::sync::OnceLock<indicatif::ProgressBar> = std::sync::OnceLock::new();

/// Writes `bytes` (whole lines) to stderr, the progress bar lifted around them when one is
/// drawn. The learner's log (`main`'s tracing writer, [`StderrBelowBar`]) and its actors'
/// passed-through lines (`children`) write here.
pub fn write_stderr(bytes: &[u8]) -> std::io::Result<()> {
    let write = || {
        let mut out = std::io::stderr().lock();
        out.write_all(bytes)?;
        out.flush()
    };
    match BAR.get() {
        Some(bar) if !bar.is_hidden() => bar.suspend(write),
        _ => write(),
    }
}

/// A `tracing` writer to stderr below the progress bar ([`write_stderr`]): each event is
/// formatted whole and written once.
#[derive(Debug, Clone, Copy, Default)]
pub struct StderrBelowBar;

impl std::io::Write for StderrBelowBar {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        write_stderr(buf).map(|()| buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for StderrBelowBar {
    type Writer = StderrBelowBar;

    fn make_writer(&'a self) -> Self::Writer {
        *self
    }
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
        // The first run of this process draws the bar every other stderr writer lifts; a
        // second (tests that run several) draws its own without.
        let _ = BAR.set(bar.clone());
        Self::Bar(bar)
    }

    fn show(&self, line: &MetricsLine, total_env_steps: u64, last_eval: Option<f64>, left_s: Option<f64>, rates: (f64, f64)) {
        match self {
            Self::Bar(bar) => {
                bar.set_position(line.env_steps.min(total_env_steps));
                bar.set_message(progress_message(line, total_env_steps, last_eval, left_s, rates));
            }
            Self::Lines => eprintln!("{}", progress_line(line, total_env_steps, last_eval, left_s, rates)),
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
                Mean { key: "losses/qf_loss", value: f64::NAN },
                Mean { key: "losses/actor_loss", value: f64::INFINITY },
                Mean { key: "losses/qf1_values", value: f64::NEG_INFINITY },
                Mean { key: "losses/repr_encoder", value: 0.25 },
            ]),
            policy_lag_max: Some(3),
            ..MetricsLine::default()
        };
        let v: serde_json::Value = serde_json::to_value(&line).unwrap();
        let o = v.as_object().unwrap();
        assert_eq!(o["losses/qf_loss"], "NaN");
        assert_eq!(o["losses/actor_loss"], "inf");
        assert_eq!(o["losses/qf1_values"], "-inf");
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

    /// A line with every optional value present and one scalar of each algorithm and
    /// representation.
    fn full_line() -> MetricsLine {
        let named = named_scalars();
        MetricsLine {
            policy_lag: Some(1.5),
            policy_lag_max: Some(3),
            episodic_return: Some(-4.0),
            eval_return: Some(2.0),
            eval_return_std: Some(0.5),
            env_steps_per_s: 123.0,
            losses: Losses(named.into_iter().map(|(key, _)| Mean { key, value: 1.0 }).collect()),
            ..MetricsLine::default()
        }
    }

    #[test]
    fn the_table_names_every_field_of_the_line_and_nothing_else() {
        let v = serde_json::to_value(full_line()).unwrap();
        let written: std::collections::BTreeSet<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        let named = named_scalars();
        let table: std::collections::BTreeSet<&str> = FIELDS.iter().map(|(name, _)| *name).chain(named.iter().map(|(name, _)| *name)).collect();
        assert_eq!(written, table, "metrics.jsonl's fields against FIELDS and the SCALARS");
        assert!(written.contains("SPS") && written.contains("losses/qf_loss") && !written.contains("env_steps_per_s"));
        for (old, new) in RENAMED {
            assert!(!table.contains(old) && table.contains(new), "{old} → {new}");
        }
    }

    #[test]
    fn tensorboard_carries_every_number_of_the_line_under_the_same_name() {
        let line = full_line();
        let tags: std::collections::BTreeMap<String, f32> = scalars(&line).into_iter().collect();
        assert_eq!(tags["charts/SPS"], 123.0);
        assert_eq!(tags["charts/episodic_return"], -4.0);
        assert_eq!(tags["losses/qf_loss"], 1.0);
        assert_eq!(tags["losses/repr_decoder"], 1.0);
        assert!(!tags.contains_key("charts/env_steps") && !tags.contains_key("charts/stage"), "the step and the text are no scalars");
        // Every other field of the table is there, under its name or charts/ + its name.
        for (name, _) in FIELDS.iter().filter(|(n, _)| !["env_steps", "stage"].contains(n)) {
            assert!(tags.contains_key(&tensorboard_tag(name)), "{name} is not in TensorBoard: {tags:?}");
        }
        // A diverged loss is still drawn (as NaN), not dropped.
        let mut nan = full_line();
        nan.losses.0[0].value = f64::NAN;
        assert!(scalars(&nan).iter().any(|(t, v)| t == "losses/qf_loss" && v.is_nan()));
    }

    /// `docs/metrics.md` is [`table_markdown`]'s text; `ACR_BLESS=1` rewrites it.
    #[test]
    fn metrics_table_in_the_docs_is_the_codes() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/metrics.md");
        let want = table_markdown();
        if std::env::var_os("ACR_BLESS").is_some() {
            std::fs::write(&path, &want).unwrap();
        }
        let have = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            have == want,
            "{} differs from the code's table: run `ACR_BLESS=1 cargo test -p learner --lib metrics_table` and commit it",
            path.display()
        );
    }

    #[test]
    fn shown_rates_do_not_swing_with_the_replay_ratio_hold_and_the_line_names_the_actors() {
        // Lines every 5 s alternating 430 steps/s 2 upd/s and 0 steps/s 234 upd/s (a hold).
        let mut eta = Eta::default();
        let mut shown = Vec::new();
        for i in 0..40 {
            let (sps, ups) = if i % 2 == 0 { (430.0, 2.0) } else { (0.0, 234.0) };
            let line = MetricsLine { wall_s: 5.0 * i as f64, stage: Stage::Policy, env_steps_per_s: sps, updates_per_s: ups, ..MetricsLine::default() };
            eta.update(&line, 1_000_000);
            shown.push(eta.shown_rates());
        }
        let late = &shown[20..];
        let (lo, hi) = late.iter().fold((f64::MAX, f64::MIN), |(lo, hi), r| (lo.min(r.0), hi.max(r.0)));
        assert!(lo > 150.0 && hi < 280.0, "steps/s shown between {lo} and {hi}, the mean is 215");
        let line = MetricsLine { env_steps: 10, actors_alive: 2, ..MetricsLine::default() };
        let text = progress_line(&line, 100, None, None, eta.shown_rates());
        assert!(text.contains("| actors 2 |"), "{text}");
        assert!(!text.contains("430 steps/s"), "{text}");
        // At the budget, nothing is left.
        let done = MetricsLine { env_steps: 100, ..MetricsLine::default() };
        assert!(progress_line(&done, 100, None, Some(30.0), (0.0, 0.0)).ends_with("left 0s"));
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
