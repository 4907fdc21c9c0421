//! `acr-grid emit-slurm`: the grid as a SLURM job array, one array task per cell.
//!
//! Each array task runs `acr-grid run-cell GRID --cell TASK/METHOD/seed-N`: the same binary and
//! the same resume-or-skip rule as `acr-grid run`, for its one cell, in the same folder layout
//! under the runs folder, which must be shared by the nodes (the usual cluster home or scratch
//! file system). Submitting the script again is safe: done cells exit at once, interrupted ones
//! are resumed, and a cell still running elsewhere is waited for (its lock). `acr-grid report`
//! on any machine that sees the folder collects the results.
//!
//! The script names the cells, not only their indices, so that a grid file edited after the
//! script was written cannot shift an array index onto another cell. With `--time`, SLURM is
//! asked to send SIGTERM to `run-cell` two minutes before the limit (`--signal=B:TERM@120`),
//! which stops the learner with a checkpoint; the next submission resumes it.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::plan::ResolvedCell;
use super::spec::Grid;

/// What the script asks of SLURM, beside the array.
#[derive(Debug, Clone, Default)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (SLURM's format, e.g. `12:00:00`).
    pub time: Option<String>,
    /// `--cpus-per-task` (a learner and its actors).
    pub cpus_per_task: u32,
    /// `--mem` (SLURM's format, e.g. `8G`).
    pub mem: Option<String>,
    /// The array's `%N`: at most this many cells at once.
    pub max_parallel: Option<usize>,
    /// More `#SBATCH` lines, as given (e.g. `--account=rl`).
    pub extra: Vec<String>,
    /// `run-cell --retries`.
    pub retries: u32,
}

/// The programs and folders the script names, all absolute.
#[derive(Debug, Clone)]
pub struct SlurmPaths {
    pub acr_grid: PathBuf,
    pub learner: PathBuf,
    pub actor: Option<PathBuf>,
    pub grid_file: PathBuf,
    pub runs_dir: PathBuf,
    /// The job's working folder (`--chdir`).
    pub workdir: PathBuf,
    /// Where each array task's output goes (`<grid>/slurm/`).
    pub log_dir: PathBuf,
    /// Where the script itself is written.
    pub script: PathBuf,
}

/// A word for bash, single-quoted.
fn quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

fn q(path: &Path) -> String {
    quote(&path.display().to_string())
}

/// The sbatch script for `cells` of `grid`.
pub fn script(grid: &Grid, cells: &[ResolvedCell], paths: &SlurmPaths, opts: &SlurmOptions) -> String {
    let mut s = String::new();
    let n = cells.len();
    let _ = writeln!(s, "#!/bin/bash");
    let _ = writeln!(s, "# Written by `acr-grid emit-slurm`: grid `{}` ({}), {n} cells, one array task each.", grid.file.name, paths.grid_file.display());
    let _ = writeln!(s, "# Submit: sbatch {}", q(&paths.script));
    let _ = writeln!(s, "# Submitting again is safe: done cells exit at once, interrupted ones resume from their checkpoint.");
    let _ = writeln!(
        s,
        "# Results: {}/{}/<task>/<method>/seed-<n>/; report: {} report {} --runs-dir {}",
        paths.runs_dir.display(),
        grid.file.name,
        q(&paths.acr_grid),
        q(&paths.grid_file),
        q(&paths.runs_dir)
    );
    let _ = writeln!(s, "#SBATCH --job-name={}", quote(&format!("acr-{}", grid.file.name)));
    let max = opts.max_parallel.map(|m| format!("%{m}")).unwrap_or_default();
    let _ = writeln!(s, "#SBATCH --array=0-{}{max}", n.saturating_sub(1));
    let _ = writeln!(s, "#SBATCH --ntasks=1");
    let _ = writeln!(s, "#SBATCH --cpus-per-task={}", opts.cpus_per_task.max(1));
    let _ = writeln!(s, "#SBATCH --output={}", paths.log_dir.join("%A_%a.out").display());
    let _ = writeln!(s, "#SBATCH --chdir={}", paths.workdir.display());
    if let Some(time) = &opts.time {
        let _ = writeln!(s, "#SBATCH --time={time}");
        let _ = writeln!(s, "#SBATCH --signal=B:TERM@120");
    }
    if let Some(partition) = &opts.partition {
        let _ = writeln!(s, "#SBATCH --partition={partition}");
    }
    if let Some(mem) = &opts.mem {
        let _ = writeln!(s, "#SBATCH --mem={mem}");
    }
    for extra in &opts.extra {
        let _ = writeln!(s, "#SBATCH {extra}");
    }
    let _ = writeln!(s, "set -euo pipefail");
    let _ = writeln!(s, "CELLS=(");
    for (i, rc) in cells.iter().enumerate() {
        let _ = writeln!(s, "  {}  # {i}", quote(&rc.cell.id()));
    }
    let _ = writeln!(s, ")");
    let _ = writeln!(s, "CELL=\"${{CELLS[$SLURM_ARRAY_TASK_ID]}}\"");
    let _ = writeln!(s, "echo \"acr-grid: array task $SLURM_ARRAY_TASK_ID of job $SLURM_ARRAY_JOB_ID: cell $CELL on $(hostname)\"");
    let mut cmd = format!(
        "exec {} run-cell {} --runs-dir {} --cell \"$CELL\" --retries {} --learner {}",
        q(&paths.acr_grid),
        q(&paths.grid_file),
        q(&paths.runs_dir),
        opts.retries,
        q(&paths.learner)
    );
    if let Some(actor) = &paths.actor {
        cmd.push_str(&format!(" --actor {}", q(actor)));
    }
    let _ = writeln!(s, "{cmd}");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_are_quoted_for_bash() {
        assert_eq!(quote("plain"), "'plain'");
        assert_eq!(quote("it's"), r"'it'\''s'");
    }
}
