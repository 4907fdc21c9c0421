//! `acr-grid`: experiment grids of learner runs: run (and resume) them, report them, plot
//! runs, and spread them over SLURM. The logic is `learner::grid`; this is the command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use learner::grid::cell::{self, CellState};
use learner::grid::plan::{self, Learner};
use learner::grid::report;
use learner::grid::runner::{self, RunOptions};
use learner::grid::slurm::{self, SlurmOptions, SlurmPaths};
use learner::grid::spec::Grid;
use learner::grid::{figures, output, stats};

/// Experiment grids of ACR learner runs (tasks × methods × seeds, from a grid file; see
/// deploy/experiments/README.md). Every cell is a real `learner` run in
/// RUNS/<grid>/<task>/<method>/seed-<n>/; a grid can be stopped at any moment (Ctrl-C, kill,
/// a lost machine) and `run` again continues it: done cells are skipped, interrupted ones
/// resumed from their newest checkpoint.
///
/// Exit status: 0 when every cell asked for is done (or the command succeeded); 1 when some
/// cell failed or is still missing; 2 on bad arguments or a bad grid; 130 when stopped by a
/// signal.
#[derive(Debug, Parser)]
#[command(name = "acr-grid", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run every cell of the grid that is not done (resuming interrupted ones), then report.
    Run {
        #[command(flatten)]
        grid: GridArgs,
        #[command(flatten)]
        tools: Tools,
        /// Learners at once. Default: what the cores hold, a cell taking 1 + actors/4 cores
        /// (1.5 with the default two actors: one cell on 2 cores).
        #[arg(long, value_name = "N")]
        jobs: Option<usize>,
        #[command(flatten)]
        retry: RetryArgs,
        /// Seconds between progress lines while cells run.
        #[arg(long, value_name = "S", default_value_t = 30.0)]
        progress_interval_s: f64,
        /// Do not write the report at the end.
        #[arg(long)]
        no_report: bool,
    },
    /// Run one cell (what each SLURM array task does): skip it if done, resume it if
    /// interrupted, start it otherwise. No report.
    RunCell {
        #[command(flatten)]
        grid: GridArgs,
        #[command(flatten)]
        tools: Tools,
        /// The cell as TASK/METHOD/seed-N.
        #[arg(long, value_name = "ID", conflicts_with = "index", required_unless_present = "index")]
        cell: Option<String>,
        /// The cell by its position in the grid's order (tasks, methods, seeds; from 0).
        #[arg(long, value_name = "N")]
        index: Option<usize>,
        #[command(flatten)]
        retry: RetryArgs,
    },
    /// Validate every cell with the learner (`--check`) and print the cells with their
    /// overrides, without running anything.
    Check {
        #[command(flatten)]
        grid: GridArgs,
        #[command(flatten)]
        tools: Tools,
    },
    /// The state of every cell: done, running, interrupted (how far), not started.
    Status {
        #[command(flatten)]
        grid: GridArgs,
        /// One JSON object per cell instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Write the report of the grid (what it has; what is missing): report.md, table.json,
    /// curves.png, final.png in RUNS/<grid>/.
    Report {
        #[command(flatten)]
        grid: GridArgs,
        /// The actor binary that measures the zero and random policies (cached in
        /// baselines.json). Default: $ACR_ACTOR, else `actor` next to this program.
        #[arg(long, value_name = "PATH")]
        actor: Option<PathBuf>,
    },
    /// Draw the curves of any run folders (each with a metrics.jsonl) into one PNG.
    Plot {
        /// Run folders, e.g. runs/quickstart or runs/smoke/pusher/td3/seed-0.
        #[arg(required = true, value_name = "RUN_DIR")]
        runs: Vec<PathBuf>,
        /// The PNG to write.
        #[arg(short, long, value_name = "FILE", default_value = "curves.png")]
        output: PathBuf,
        /// The metrics.jsonl field to draw (e.g. episodic_return, losses/qf_loss; docs/metrics.md
        /// lists them; an older run's names are read as today's).
        #[arg(long, default_value = "eval_return")]
        metric: String,
        /// The figure's title.
        #[arg(long)]
        title: Option<String>,
    },
    /// Write an sbatch script that runs the grid as a SLURM job array, one array task per
    /// cell (`acr-grid run-cell`), results in the shared runs folder.
    EmitSlurm {
        #[command(flatten)]
        grid: GridArgs,
        #[command(flatten)]
        tools: Tools,
        /// The script to write. Default: RUNS/<grid>/slurm/grid.sbatch.
        #[arg(short, long, value_name = "FILE")]
        output: Option<PathBuf>,
        /// Only the cells that are not done yet.
        #[arg(long)]
        pending: bool,
        /// The SLURM partition (default: the cluster's default one).
        #[arg(long)]
        partition: Option<String>,
        /// Time limit per cell (SLURM's format, e.g. 12:00:00); two minutes before it SLURM
        /// signals run-cell, whose learner checkpoints and stops (resubmit to continue).
        #[arg(long)]
        time: Option<String>,
        /// CPUs per cell. Default: 1 + actors/4 rounded up (2 with the default two actors).
        #[arg(long, value_name = "N")]
        cpus_per_task: Option<u32>,
        /// Memory per cell (SLURM's format, e.g. 8G).
        #[arg(long)]
        mem: Option<String>,
        /// At most this many cells at once (the array's %N).
        #[arg(long, value_name = "N")]
        max_parallel: Option<usize>,
        /// A further #SBATCH option, as given (e.g. --sbatch-arg=--account=rl); repeatable.
        #[arg(long = "sbatch-arg", value_name = "OPTION", allow_hyphen_values = true)]
        sbatch_args: Vec<String>,
        #[command(flatten)]
        retry: RetryArgs,
    },
}

#[derive(Debug, Args)]
struct GridArgs {
    /// The grid file (TOML; see deploy/experiments/README.md).
    #[arg(value_name = "GRID")]
    file: PathBuf,
    /// The folder that holds grid folders (RUNS/<grid>/…).
    #[arg(long, value_name = "DIR", default_value = "runs")]
    runs_dir: PathBuf,
}

#[derive(Debug, Args)]
struct Tools {
    /// The learner binary. Default: $ACR_LEARNER, else `learner` next to this program.
    #[arg(long, value_name = "PATH")]
    learner: Option<PathBuf>,
    /// The actor binary, for the report's zero and random policies. Default: $ACR_ACTOR, else
    /// `actor` next to this program.
    #[arg(long, value_name = "PATH")]
    actor: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct RetryArgs {
    /// Resumes of a learner that fails (e.g. killed) before its cell counts as failed; a learner
    /// that refused its input (exit status 2) is not retried.
    #[arg(long, value_name = "N", default_value_t = 1)]
    retries: u32,
}

/// A binary given, or named by `var`, or next to this program.
fn find_binary(given: Option<&Path>, var: &str, name: &str) -> anyhow::Result<PathBuf> {
    let path = match (given, std::env::var_os(var)) {
        (Some(p), _) => p.to_path_buf(),
        (None, Some(p)) => PathBuf::from(p),
        (None, None) => std::env::current_exe()?.with_file_name(name),
    };
    anyhow::ensure!(
        path.is_file(),
        "expected the {name} binary at {}, found nothing: build it (cargo build --release --bins) or give --{name} / ${var}",
        path.display()
    );
    Ok(runner::absolute(&path))
}

impl Tools {
    fn learner(&self) -> anyhow::Result<Learner> {
        Ok(Learner { path: find_binary(self.learner.as_deref(), "ACR_LEARNER", "learner")? })
    }
    fn actor(&self) -> Option<PathBuf> {
        find_binary(self.actor.as_deref(), "ACR_ACTOR", "actor").ok()
    }
}

/// Why `main` exits as it does.
enum Failure {
    /// Bad arguments, a bad grid (and whatever stops the runner before a cell runs): exit 2.
    Usage(anyhow::Error),
    /// Cells failed or are missing: exit 1, with this message.
    Incomplete(String),
    /// A signal stopped the run: exit 130.
    Stopped,
}

impl From<anyhow::Error> for Failure {
    fn from(e: anyhow::Error) -> Self {
        Failure::Usage(e)
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    if matches!(cli.command, Cmd::Check { .. } | Cmd::Status { .. }) {
        // These only print: a closed stdout (`acr-grid status | head`) ends them quietly, as
        // it ends `ls`, rather than as a panic in `println!`. (Not for the commands that run
        // learners, which must not die on a write and leave their learners behind.)
        // SAFETY: the first thing the program does, before any thread starts.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Usage(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
        Err(Failure::Incomplete(message)) => {
            eprintln!("acr-grid: {message}");
            ExitCode::from(1)
        }
        Err(Failure::Stopped) => {
            eprintln!("acr-grid: stopped; `acr-grid run` continues the grid");
            ExitCode::from(130)
        }
    }
}

fn load(args: &GridArgs) -> anyhow::Result<Grid> {
    Ok(Grid::load(&args.file)?)
}

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Cmd::Run { grid: args, tools, jobs, retry, progress_interval_s, no_report } => {
            let grid = load(&args)?;
            let learner = tools.learner()?;
            let cells = plan::cells(&grid, &args.runs_dir);
            let resolved = runner::prepare(&grid, &learner, &cells)?;
            write_plan(&grid, &args.runs_dir, &resolved)?;
            let opts = RunOptions {
                jobs: jobs.unwrap_or_else(|| runner::default_jobs(&resolved)),
                retries: retry.retries,
                progress_every: Duration::from_secs_f64(progress_interval_s.max(1.0)),
            };
            let summary = runner::run_cells(&grid, &learner, &resolved, &opts)?;
            if !no_report {
                let report = report::build(&grid, &args.runs_dir, tools.actor().as_deref())?;
                let written = output::write(&report, &args.runs_dir)?;
                print_table(&report);
                eprintln!("report: {} and {}", written.markdown.display(), written.table.display());
                for f in &written.figures {
                    eprintln!("figure: {}", f.display());
                }
            }
            finish(summary)
        }
        Cmd::RunCell { grid: args, tools, cell, index, retry } => {
            let grid = load(&args)?;
            let learner = tools.learner()?;
            let cells = plan::cells(&grid, &args.runs_dir);
            let chosen = match (cell, index) {
                (Some(id), _) => plan::find_cell(&cells, &id)
                    .with_context(|| format!("grid {}: no cell {id:?} (expected TASK/METHOD/seed-N)", grid.path.display()))?,
                (None, Some(i)) => cells
                    .get(i)
                    .with_context(|| format!("grid {}: no cell {i}: it has {} (0 to {})", grid.path.display(), cells.len(), cells.len().saturating_sub(1)))?,
                (None, None) => unreachable!("clap requires --cell or --index"),
            };
            let resolved = runner::prepare(&grid, &learner, std::slice::from_ref(chosen))?;
            let opts = RunOptions { jobs: 1, retries: retry.retries, progress_every: Duration::from_secs(60) };
            finish(runner::run_cells(&grid, &learner, &resolved, &opts)?)
        }
        Cmd::Check { grid: args, tools } => {
            let grid = load(&args)?;
            let learner = tools.learner()?;
            let cells = plan::cells(&grid, &args.runs_dir);
            let resolved = runner::prepare(&grid, &learner, &cells)?;
            for rc in &resolved {
                println!("{:>3}  {}  ({})", rc.cell.index, rc.cell.id(), rc.cell.dir.display());
                println!("     learner --config {} --set {}", rc.cell.config.display(), rc.overrides.join(" --set "));
            }
            eprintln!(
                "grid {}: {} cells, every config accepted by {}; --jobs default {} ({} cores per cell)",
                grid.file.name,
                resolved.len(),
                learner.path.display(),
                runner::default_jobs(&resolved),
                runner::cores_per_cell(&resolved)
            );
            Ok(())
        }
        Cmd::Status { grid: args, json } => {
            let grid = load(&args)?;
            let cells = report::collect(&grid, &args.runs_dir)?;
            for c in &cells {
                let t = c.timeline.as_ref();
                if json {
                    let v = serde_json::json!({
                        "cell": c.cell.id(), "index": c.cell.index, "dir": c.cell.dir,
                        "state": if c.running { "running" } else { c.state.word() },
                        "env_steps": t.map(|t| t.env_steps), "budget": c.cell.budget,
                        "evaluations": t.map(|t| t.evals.len()),
                        "last_eval_return": t.and_then(|t| t.evals.last()).map(|p| p.eval_return),
                        "learner_launches": t.map(|t| t.launches),
                        "runner_launches": c.record.as_ref().map(|r| r.launches.len()),
                    });
                    println!("{v}");
                } else {
                    let last = t.and_then(|t| t.evals.last()).map_or_else(|| "-".into(), |p| format!("{:.2}", p.eval_return));
                    println!("{:<44} {:<60} last eval {last}", c.cell.id(), c.describe());
                }
            }
            let done = cells.iter().filter(|c| c.state == CellState::Done).count();
            let running = cells.iter().filter(|c| c.running).count();
            eprintln!("grid {}: {done}/{} done, {running} running", grid.file.name, cells.len());
            Ok(())
        }
        Cmd::Report { grid: args, actor } => {
            let grid = load(&args)?;
            let actor = find_binary(actor.as_deref(), "ACR_ACTOR", "actor").ok();
            let report = report::build(&grid, &args.runs_dir, actor.as_deref())?;
            let written = output::write(&report, &args.runs_dir)?;
            print_table(&report);
            eprintln!("report: {} and {}", written.markdown.display(), written.table.display());
            for f in &written.figures {
                eprintln!("figure: {}", f.display());
            }
            let missing = report.cells.len() - report.n_done();
            if missing > 0 {
                eprintln!("acr-grid: {missing} of {} cells are not done yet (listed in the report)", report.cells.len());
            }
            Ok(())
        }
        Cmd::Plot { runs, output, metric, title } => {
            // A name from before the one vocabulary means today's (the lines are read so too).
            let metric = learner::service::metrics::RENAMED
                .iter()
                .find(|(old, _)| *old == metric)
                .map_or(metric.clone(), |(_, new)| new.to_string());
            let mut read = Vec::new();
            for dir in &runs {
                let lines = cell::read_metrics(&dir.join("metrics.jsonl"))
                    .with_context(|| format!("{} is not a run folder", dir.display()))?;
                read.push((dir, lines));
            }
            // A name no run has is a typo, not an empty figure.
            let known: std::collections::BTreeSet<String> = read.iter().flat_map(|(_, lines)| cell::numeric_fields(lines)).collect();
            if !known.contains(&metric) {
                let names: Vec<&str> = known.iter().map(String::as_str).collect();
                return Err(anyhow::anyhow!(
                    "--metric {metric}: no line of these runs' metrics.jsonl has it; the fields they have: {}",
                    names.join(", ")
                )
                .into());
            }
            let mut curves = Vec::new();
            for (dir, lines) in &read {
                let points = cell::series(lines, &metric);
                if points.is_empty() {
                    eprintln!("acr-grid: {} has no `{metric}` values yet", dir.display());
                }
                let auc = if metric == "eval_return" {
                    let evals = cell::Timeline::from_lines(lines).evals;
                    stats::auc(&evals).map(|a| format!(", AUC {a:.2}")).unwrap_or_default()
                } else {
                    String::new()
                };
                curves.push(figures::RunCurve { label: format!("{}{auc}", run_label(dir)), points });
            }
            let title = title.unwrap_or_else(|| if metric == "eval_return" { "Evaluation return".into() } else { metric.clone() });
            figures::runs(&curves, &metric, &title, &output)?;
            eprintln!("figure: {}", output.display());
            Ok(())
        }
        Cmd::EmitSlurm {
            grid: args,
            tools,
            output,
            pending,
            partition,
            time,
            cpus_per_task,
            mem,
            max_parallel,
            sbatch_args,
            retry,
        } => {
            let grid = load(&args)?;
            let learner = tools.learner()?;
            let mut cells = plan::cells(&grid, &args.runs_dir);
            if pending {
                cells.retain(|c| cell::state(&c.dir, c.budget) != CellState::Done);
                if cells.is_empty() {
                    eprintln!("grid {}: every cell is done; nothing to submit", grid.file.name);
                    return Ok(());
                }
            }
            let resolved = runner::prepare(&grid, &learner, &cells)?;
            let runs_dir = runner::absolute(&args.runs_dir);
            let grid_dir = grid.dir(&runs_dir);
            let log_dir = grid_dir.join("slurm");
            std::fs::create_dir_all(&log_dir).with_context(|| format!("cannot create {}", log_dir.display()))?;
            let script_path = runner::absolute(&output.unwrap_or_else(|| log_dir.join("grid.sbatch")));
            let paths = SlurmPaths {
                acr_grid: runner::absolute(&std::env::current_exe().context("cannot find this program's path")?),
                learner: learner.path.clone(),
                actor: tools.actor(),
                grid_file: runner::absolute(&grid.path),
                runs_dir,
                workdir: runner::absolute(Path::new(".")),
                log_dir,
                script: script_path.clone(),
            };
            let opts = SlurmOptions {
                partition,
                time,
                cpus_per_task: cpus_per_task.unwrap_or_else(|| runner::cores_per_cell(&resolved).ceil() as u32),
                mem,
                max_parallel,
                extra: sbatch_args,
                retries: retry.retries,
            };
            let text = slurm::script(&grid, &resolved, &paths, &opts);
            cell::write_atomically(&script_path, text.as_bytes())?;
            println!("{}", script_path.display());
            eprintln!(
                "wrote {} ({} array tasks); submit it with: sbatch {}",
                script_path.display(),
                resolved.len(),
                script_path.display()
            );
            Ok(())
        }
    }
}

/// A run's name in a legend: the last three parts of its folder (task/method/seed-n in a grid).
fn run_label(dir: &Path) -> String {
    let dir = runner::absolute(dir);
    let parts: Vec<String> = dir.components().rev().take(3).map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
    parts.into_iter().rev().collect::<Vec<_>>().join("/")
}

/// `RUNS/<grid>/plan.json`: every cell with its learner command line (for people and audits).
fn write_plan(grid: &Grid, runs_dir: &Path, resolved: &[plan::ResolvedCell]) -> anyhow::Result<()> {
    let dir = grid.dir(runs_dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let cells: Vec<serde_json::Value> = resolved
        .iter()
        .map(|rc| {
            serde_json::json!({
                "cell": rc.cell.id(), "index": rc.cell.index, "dir": rc.cell.dir, "config": rc.cell.config,
                "budget": rc.cell.budget, "run_name": rc.run_name, "overrides": rc.overrides,
            })
        })
        .collect();
    let plan = serde_json::json!({ "grid": grid.file.name, "grid_file": runner::absolute(&grid.path), "cells": cells });
    cell::write_atomically(&dir.join("plan.json"), serde_json::to_string_pretty(&plan)?.as_bytes())
}

fn print_table(report: &report::Report) {
    let pm = |m: Option<f64>, s: Option<f64>| match (m, s) {
        (Some(m), Some(s)) => format!("{m:.2} ± {s:.2}"),
        _ => "-".into(),
    };
    println!(
        "{:<18} {:<26} {:>5} {:>17} {:>17} {:>17} {:>17}",
        "task", "method", "seeds", "final", "AUC", "zero policy", "random policy"
    );
    for r in &report.rows {
        println!(
            "{:<18} {:<26} {:>5} {:>17} {:>17} {:>17} {:>17}",
            r.task,
            r.method,
            format!("{}/{}", r.seeds, r.seeds_expected),
            pm(r.final_mean, r.final_std),
            pm(r.auc_mean, r.auc_std),
            pm(r.zero_mean, r.zero_std),
            pm(r.random_mean, r.random_std)
        );
    }
}

fn finish(summary: runner::RunSummary) -> Result<(), Failure> {
    if summary.stopped {
        return Err(Failure::Stopped);
    }
    if summary.done < summary.total {
        let mut message = format!("{} of {} cells are done", summary.done, summary.total);
        for (cell, why) in &summary.failed {
            message.push_str(&format!("\n  {cell}: {why}"));
        }
        return Err(Failure::Incomplete(message));
    }
    eprintln!("acr-grid: all {} cells done", summary.total);
    Ok(())
}
