//! The grid's report: per task and method, the statistics of [`super::stats`] over the seeds
//! that are done, beside the zero-action and the uniform-random policy on the same task; what
//! is missing; the same as JSON (`table.json`); and the figures ([`super::figures`]).
//!
//! Only **done** cells enter the statistics (a run cut short has no final evaluation at its
//! budget); every other cell is listed as missing with its state and how far it got. The zero
//! and random policies' returns come from `actor --env ENV --rollout zero|random --episodes N
//! --seed S` (the grid's `baseline_episodes` and `baseline_seed`), cached in the grid folder's
//! `baselines.json`; their std is over episodes.

use std::fmt::Write as _;
use std::path::Path;
use std::process::{Command, Stdio};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::cell::{self, CellLock, CellRecord, CellState, EvalPoint, Timeline};
use super::plan::{self, Cell};
use super::spec::Grid;
use super::stats::{self, MeanPoint};

/// One cell as the report sees it.
#[derive(Debug, Clone)]
pub struct CellResult {
    pub cell: Cell,
    pub state: CellState,
    /// Another process holds the cell's lock (it is running now).
    pub running: bool,
    /// Its history, if it has started.
    pub timeline: Option<Timeline>,
    /// Launches of its learner by the runner (from `cell.json`), if it has a record.
    pub record: Option<CellRecord>,
}

impl CellResult {
    /// The last evaluation's return (done cells only).
    pub fn final_return(&self) -> Option<f64> {
        (self.state == CellState::Done).then(|| self.timeline.as_ref()?.evals.last().map(|p| p.eval_return)).flatten()
    }
    fn evals(&self) -> &[EvalPoint] {
        self.timeline.as_ref().map_or(&[], |t| &t.evals)
    }
    /// `done`, `running`, `interrupted (…)` or `not started`, for tables.
    pub fn describe(&self) -> String {
        match (&self.state, self.running) {
            (CellState::Done, _) => "done".into(),
            (_, true) => format!("running ({} of {} steps)", self.timeline.as_ref().map_or(0, |t| t.env_steps), self.cell.budget),
            (CellState::Interrupted { why, env_steps }, false) => {
                format!("interrupted at {env_steps} of {} steps ({why})", self.cell.budget)
            }
            (CellState::NotStarted, false) => "not started".into(),
        }
    }
}

/// Reads every cell of the grid from its folder.
pub fn collect(grid: &Grid, runs_dir: &Path) -> anyhow::Result<Vec<CellResult>> {
    plan::cells(grid, runs_dir)
        .into_iter()
        .map(|cell| {
            let state = cell::state(&cell.dir, cell.budget);
            let timeline = match state {
                CellState::NotStarted => None,
                _ => Some(Timeline::of_run(&cell.dir).with_context(|| format!("cell {}", cell.id()))?),
            };
            let record = CellRecord::read(&cell.dir)?;
            let running = state != CellState::Done && CellLock::is_held(&cell.dir);
            Ok(CellResult { cell, state, running, timeline, record })
        })
        .collect()
}

/// Mean and std of one baseline policy on one task.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Baseline {
    pub mean: f64,
    pub std: f64,
}

/// One row of the report: a task and a method over its done seeds.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub task: String,
    pub method: String,
    /// The method's legend label.
    pub label: String,
    /// `run.env` of the task's runs.
    pub env: String,
    /// Seeds done (the statistics are over these).
    pub seeds: usize,
    pub seeds_expected: usize,
    /// Seeds not done yet.
    pub missing_seeds: Vec<u64>,
    pub budget: u64,
    pub final_mean: Option<f64>,
    pub final_std: Option<f64>,
    pub auc_mean: Option<f64>,
    pub auc_std: Option<f64>,
    /// Highest point of the mean curve.
    pub best_mean: Option<f64>,
    /// Mean over seeds of the environment steps each run ended at.
    pub env_steps_mean: Option<f64>,
    /// Mean over seeds of each run's training seconds (the learner's count over its launches).
    pub wall_s_mean: Option<f64>,
    pub zero_mean: Option<f64>,
    pub zero_std: Option<f64>,
    pub random_mean: Option<f64>,
    pub random_std: Option<f64>,
    pub baseline_episodes: u64,
    /// Each done seed's final return, in the grid's seed order (`finals_seeds`).
    pub finals: Vec<f64>,
    pub finals_seeds: Vec<u64>,
    /// The mean curve over the done seeds.
    pub curve: Vec<MeanPoint>,
}

/// The whole report, ready to be written.
#[derive(Debug, Clone)]
pub struct Report {
    pub grid: Grid,
    pub cells: Vec<CellResult>,
    pub rows: Vec<Row>,
    /// Notes on anything odd that was found (a baseline that could not be measured, …).
    pub notes: Vec<String>,
}

impl Report {
    pub fn n_done(&self) -> usize {
        self.cells.iter().filter(|c| c.state == CellState::Done).count()
    }
}

/// The env of a task's runs: from a cell folder's config.toml, else the task config's
/// `run.env` as written, else the task's name.
fn task_env(cells: &[CellResult], task: &str, config: &Path) -> String {
    for c in cells.iter().filter(|c| c.cell.task == task) {
        if let Ok(Some(config)) = cell::folder_config(&c.cell.dir)
            && let Some(env) = config.get("run").and_then(|r| r.get("env")).and_then(|e| e.as_str())
        {
            return env.to_string();
        }
    }
    std::fs::read_to_string(config)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .and_then(|t| t.get("run")?.get("env")?.as_str().map(String::from))
        .unwrap_or_else(|| task.to_string())
}

/// The cache of baseline returns in the grid folder.
#[derive(Debug, Default, Serialize, Deserialize)]
struct BaselineCache {
    entries: Vec<BaselineEntry>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct BaselineEntry {
    env: String,
    policy: String,
    episodes: u64,
    seed: u64,
    mean_return: f64,
    std_return: f64,
}

/// `actor --env ENV --rollout POLICY --episodes N --seed S`: mean and std of the returns.
pub fn rollout(actor: &Path, env: &str, policy: &str, episodes: u64, seed: u64) -> anyhow::Result<Baseline> {
    let out = Command::new(actor)
        .args(["--env", env, "--rollout", policy, "--episodes", &episodes.to_string(), "--seed", &seed.to_string()])
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("cannot start {}", actor.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        anyhow::bail!("actor --rollout {policy} on {env} exited with {}: {}", out.status, err.trim());
    }
    let v: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim())
        .with_context(|| format!("actor --rollout {policy} on {env}: expected one JSON line"))?;
    let get = |f: &str| v[f].as_f64().with_context(|| format!("actor --rollout output: no number `{f}`"));
    Ok(Baseline { mean: get("mean_return")?, std: get("std_return")? })
}

/// Looks up (or measures with `actor`, and caches) the zero and random policies of `env`.
fn baselines(
    cache_path: &Path,
    cache: &mut BaselineCache,
    actor: Option<&Path>,
    env: &str,
    episodes: u64,
    seed: u64,
    notes: &mut Vec<String>,
) -> [Option<Baseline>; 2] {
    ["zero", "random"].map(|policy| {
        if let Some(e) = cache
            .entries
            .iter()
            .find(|e| e.env == env && e.policy == policy && e.episodes == episodes && e.seed == seed)
        {
            return Some(Baseline { mean: e.mean_return, std: e.std_return });
        }
        let Some(actor) = actor else {
            notes.push(format!("the {policy} policy on {env} is not measured: no actor binary (give --actor)"));
            return None;
        };
        match rollout(actor, env, policy, episodes, seed) {
            Ok(b) => {
                cache.entries.push(BaselineEntry {
                    env: env.to_string(),
                    policy: policy.to_string(),
                    episodes,
                    seed,
                    mean_return: b.mean,
                    std_return: b.std,
                });
                if let Ok(text) = serde_json::to_string_pretty(cache) {
                    let _ = cell::write_atomically(cache_path, text.as_bytes());
                }
                Some(b)
            }
            Err(e) => {
                notes.push(format!("the {policy} policy on {env} is not measured: {e:#}"));
                None
            }
        }
    })
}

/// Builds the report of `grid` from the cell folders under `runs_dir`; `actor` measures the
/// baselines not cached yet.
pub fn build(grid: &Grid, runs_dir: &Path, actor: Option<&Path>) -> anyhow::Result<Report> {
    let cells = collect(grid, runs_dir)?;
    let grid_dir = grid.dir(runs_dir);
    std::fs::create_dir_all(&grid_dir).with_context(|| format!("cannot create {}", grid_dir.display()))?;
    let cache_path = grid_dir.join("baselines.json");
    let mut cache: BaselineCache = std::fs::read_to_string(&cache_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let mut notes = Vec::new();
    let mut rows = Vec::new();
    let f = &grid.file;
    for (task, config) in f.tasks.iter().zip(&grid.task_configs) {
        let env = task_env(&cells, &task.name, config);
        let [zero, random] = baselines(&cache_path, &mut cache, actor, &env, f.baseline_episodes, f.baseline_seed, &mut notes);
        for method in &f.methods {
            let ours: Vec<&CellResult> =
                cells.iter().filter(|c| c.cell.task == task.name && c.cell.method == method.name).collect();
            let done: Vec<&CellResult> = ours.iter().copied().filter(|c| c.state == CellState::Done).collect();
            for c in &done {
                check_eval_count(c, &mut notes);
            }
            let finals: Vec<f64> = done.iter().filter_map(|c| c.final_return()).collect();
            let aucs: Vec<f64> = done.iter().filter_map(|c| stats::auc(c.evals())).collect();
            let steps: Vec<f64> = done.iter().filter_map(|c| c.timeline.as_ref().map(|t| t.env_steps as f64)).collect();
            let walls: Vec<f64> = done.iter().filter_map(|c| c.timeline.as_ref().map(|t| t.wall_s)).collect();
            let curves: Vec<&[EvalPoint]> = done.iter().map(|c| c.evals()).collect();
            let curve = if curves.is_empty() { Vec::new() } else { stats::mean_curve(&curves) };
            let (final_mean, final_std) = split(stats::mean_std(&finals));
            let (auc_mean, auc_std) = split(stats::mean_std(&aucs));
            rows.push(Row {
                task: task.name.clone(),
                method: method.name.clone(),
                label: grid.label(method).to_string(),
                env: env.clone(),
                seeds: done.len(),
                seeds_expected: ours.len(),
                missing_seeds: ours.iter().filter(|c| c.state != CellState::Done).map(|c| c.cell.seed).collect(),
                budget: task.budget,
                final_mean,
                final_std,
                auc_mean,
                auc_std,
                best_mean: curve.iter().map(|p| p.mean).reduce(f64::max),
                env_steps_mean: stats::mean_std(&steps).map(|m| m.0),
                wall_s_mean: stats::mean_std(&walls).map(|m| m.0),
                zero_mean: zero.map(|b| b.mean),
                zero_std: zero.map(|b| b.std),
                random_mean: random.map(|b| b.mean),
                random_std: random.map(|b| b.std),
                baseline_episodes: f.baseline_episodes,
                finals: done.iter().filter_map(|c| c.final_return()).collect(),
                finals_seeds: done.iter().filter(|c| c.final_return().is_some()).map(|c| c.cell.seed).collect(),
                curve,
            });
        }
    }
    Ok(Report { grid: grid.clone(), cells, rows, notes })
}

fn split(x: Option<(f64, f64)>) -> (Option<f64>, Option<f64>) {
    (x.map(|v| v.0), x.map(|v| v.1))
}

/// The learner's summary lists every evaluation of the run; the curve read from
/// `metrics.jsonl` must have as many.
fn check_eval_count(c: &CellResult, notes: &mut Vec<String>) {
    let Ok(text) = std::fs::read_to_string(c.cell.dir.join("summary.json")) else { return };
    let Ok(summary) = serde_json::from_str::<serde_json::Value>(&text) else { return };
    let Some(listed) = summary["eval_returns"].as_array().map(|a| a.len()) else { return };
    let found = c.evals().len();
    if listed != found {
        notes.push(format!(
            "cell {}: summary.json lists {listed} evaluations but metrics.jsonl's history has {found}",
            c.cell.id()
        ));
    }
}

fn plural(n: usize, word: &str) -> String {
    if n == 1 { format!("1 {word}") } else { format!("{n} {word}s") }
}

fn fmt_opt(x: Option<f64>, digits: usize) -> String {
    x.map_or_else(|| "–".into(), |v| format!("{v:.digits$}"))
}

fn fmt_pm(m: Option<f64>, s: Option<f64>) -> String {
    match (m, s) {
        (Some(m), Some(s)) => format!("{m:.2} ± {s:.2}"),
        _ => "–".into(),
    }
}

/// The report as Markdown.
pub fn markdown(report: &Report, figures: &[(&str, &str)]) -> String {
    let g = &report.grid;
    let mut md = String::new();
    let _ = writeln!(md, "# Grid `{}`\n", g.file.name);
    if let Some(d) = &g.file.description {
        let _ = writeln!(md, "{d}\n");
    }
    let seeds: Vec<String> = g.file.seeds.iter().map(|s| s.to_string()).collect();
    let _ = writeln!(
        md,
        "Grid file `{}`: {} × {} × seeds {} = {} cells, **{} done**. Written by acr-grid {}.\n",
        g.path.display(),
        plural(g.file.tasks.len(), "task"),
        plural(g.file.methods.len(), "method"),
        seeds.join(", "),
        report.cells.len(),
        report.n_done(),
        env!("CARGO_PKG_VERSION"),
    );
    let _ = writeln!(
        md,
        "| task | method | seeds | final return | AUC | best (mean curve) | env steps | train s/run | zero policy | random policy |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for r in &report.rows {
        let _ = writeln!(
            md,
            "| {} | {} | {}/{} | {} | {} | {} | {} | {} | {} | {} |",
            r.task,
            r.method,
            r.seeds,
            r.seeds_expected,
            fmt_pm(r.final_mean, r.final_std),
            fmt_pm(r.auc_mean, r.auc_std),
            fmt_opt(r.best_mean, 2),
            fmt_opt(r.env_steps_mean, 0),
            fmt_opt(r.wall_s_mean, 0),
            fmt_pm(r.zero_mean, r.zero_std),
            fmt_pm(r.random_mean, r.random_std),
        );
    }
    let episodes = g.file.baseline_episodes;
    let _ = writeln!(
        md,
        "\n**final**: each seed's last evaluation (run when the budget is spent; the mean return of \
         `schedule.eval_episodes` episodes without exploration noise), mean ± sample std over the done seeds. \
         **AUC**: each run's evaluation curve integrated over environment steps by the trapezoid rule and divided \
         by the steps it spans (first to last evaluation): its mean return over training; mean ± std over seeds. \
         **best**: the highest point of the mean curve (curves aligned by evaluation index). **env steps**: where \
         the runs ended (stage 1 included). **train s/run**: the learner's training seconds per run, over its \
         launches. **zero / random policy**: all-zero and uniform-random actions, mean ± std over {episodes} \
         episodes at seed {}.",
        g.file.baseline_seed
    );
    if !figures.is_empty() {
        let _ = writeln!(md);
        for (file, what) in figures {
            let _ = writeln!(md, "![{what}]({file})\n");
        }
    }
    let missing: Vec<&CellResult> = report.cells.iter().filter(|c| c.state != CellState::Done).collect();
    let _ = writeln!(md, "## Missing\n");
    if missing.is_empty() {
        let _ = writeln!(md, "None: every cell is done.");
    } else {
        let _ = writeln!(md, "{} of {} cells are not in the statistics:\n", missing.len(), report.cells.len());
        for c in missing {
            let _ = writeln!(md, "- `{}`: {}", c.cell.id(), c.describe());
        }
    }
    if !report.notes.is_empty() {
        let _ = writeln!(md, "\n## Notes\n");
        for n in &report.notes {
            let _ = writeln!(md, "- {n}");
        }
    }
    let _ = writeln!(md, "\n## Cells\n");
    let _ = writeln!(md, "| cell | state | evaluations | final | AUC | env steps | train s | learner launches |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|");
    for c in &report.cells {
        let t = c.timeline.as_ref();
        let last = t.and_then(|t| t.evals.last()).map(|p| p.eval_return);
        let _ = writeln!(
            md,
            "| `{}` | {} | {} | {} | {} | {} | {} | {} |",
            c.cell.id(),
            c.describe(),
            t.map_or(0, |t| t.evals.len()),
            fmt_opt(last, 2),
            fmt_opt(stats::auc(c.evals()), 2),
            t.map_or_else(|| "–".into(), |t| t.env_steps.to_string()),
            t.map_or_else(|| "–".into(), |t| format!("{:.0}", t.wall_s)),
            t.map_or_else(|| "–".into(), |t| t.launches.to_string()),
        );
    }
    md
}
