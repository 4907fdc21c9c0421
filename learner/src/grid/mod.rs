//! Experiments as a product: a grid of learner runs (tasks × methods × seeds) that can be
//! stopped at any moment and continued, its report and figures, and its scale-out onto SLURM.
//! The `acr-grid` binary (`src/bin/acr-grid.rs`) is the command line over this module.
//!
//! Every cell is a real `learner` process started as a subprocess, in
//! `runs/<grid>/<task>/<method>/seed-<n>/`; this module knows the learner through its command
//! line and the files it writes (`config.toml`, `metrics.jsonl`, `summary.json`,
//! `checkpoints/`), plus the checkpoint reader for one case (a run that died between its final
//! checkpoint and its summary).
//!
//! # Layout
//! - [`spec`]: the grid file, parsed and checked (errors name the field).
//! - [`plan`]: the cells, their overrides (the schedule derived from the budget) and their
//!   configs as the learner resolves them (`learner --check`).
//! - [`cell`]: one cell's folder: its state, its evaluation history, the runner's record, the
//!   lock.
//! - [`runner`]: runs cells with the resume-or-skip rule, `--jobs` at a time; signals; progress.
//! - [`stats`]: final return, AUC, mean curves (pure).
//! - [`report`]: the report (Markdown, `table.json`) with the zero and random policies.
//! - [`figures`]: the PNG figures (Fig. 3 and Fig. 4 style, and any runs' curves).
//! - [`output`]: writes a report's files (the Markdown, `table.json`, the figures).
//! - [`slurm`]: the sbatch array script.

pub mod cell;
pub mod figures;
pub mod output;
pub mod plan;
pub mod report;
pub mod runner;
pub mod slurm;
pub mod spec;
pub mod stats;
