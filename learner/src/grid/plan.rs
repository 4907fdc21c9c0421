//! Cells: one learner run per (task, method, seed), with its folder, its `--set` overrides and
//! its config as the learner resolves it.
//!
//! [`cells`] lays the cells out from the grid file alone (what `report` and `status` need);
//! [`resolve`] asks the learner binary (`learner --config F --set … --check`) for every cell's
//! resolved config, which both validates it (a bad override is an error naming the cell before
//! anything runs) and gives the chunk length and representation that the budget rules need.
//!
//! # Order of the overrides
//! `--set` is applied in order, so later ones win: the budget-derived schedule (if
//! `schedule_from_budget`; `schedule.from_budget=false` if not), then the grid's `overrides`,
//! the task's, the method's, and last the three fields the grid owns: `run.seed`,
//! `run.total_env_steps` (the task's budget) and `run.name` (one per cell, see [`run_name`]).
//! Explicit overrides therefore beat derived ones.
//!
//! # The schedule derived from the budget
//! The task configs hold the paper's settings for 500k (reachers) or 1M steps; a grid's budget
//! `T` may be far shorter, so stage 1 and the evaluation period shrink with it. The rules are
//! [`crate::budget`]'s, the same code the learner derives a config's unset fields with
//! (`schedule.from_budget`), with the random steps capped at 40000 for every method
//! ([`crate::budget::PAPER_RANDOM_STEPS`], whatever a task config's
//! `schedule.max_random_steps`) so that the methods of a task get the same random steps. The
//! grid passes the derived values as explicit `--set` overrides (they are in `plan.json`'s
//! command lines); with `schedule_from_budget = false` it passes `schedule.from_budget=false`,
//! so that the cells get the task configs' values as written and the documented defaults for
//! what they leave out. In short, for a budget `T`:
//! - random steps before learning: `min(T / 3, 40000)` environment steps, the same for every
//!   method so that the comparison is fair: `schedule.random_chunks` is that many divided by the
//!   method's chunk length (`acr.k` for `acr`, `chunks` and `dyne`, 1 for `identity`, at least 2
//!   chunks). At 40000 this is the paper's 10^4 chunks of 4.
//! - pre-training `T_E` = `T_D` (`acr.pretrain_encoder_steps`, `acr.pretrain_decoder_steps`,
//!   `acr` only): `clamp(T / 20, 500, 10000)`; DynE's (`dyne` only) scaled alike.
//! - range batch (`acr.range_batch_size`, `acr` only): `clamp(T / 30, 1000, 10000)` chunks.
//! - evaluation period `schedule.eval_interval`: `clamp(T / 20, 1000, 5000)` environment steps.
//!
//! At `T` = 60k they give the stage 1 the quickstart had at that budget (5000 chunks of 4,
//! `T_E` = `T_D` = 3000, range batch 2000) and at `T` ≥ 300k the paper's (10^4 chunks of 4,
//! 10^4 steps, 10^4 chunks, `E` = 5000).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;

use super::spec::{CellOrder, Grid};
use crate::budget;
use crate::repr::RepresentationKind;

/// The paper's stage 1 at full scale: 10^4 random chunks of k = 4 steps.
pub use crate::budget::PAPER_RANDOM_STEPS;

/// The longest run name the learner accepts (`protocol::ids::MAX_RUN_ID_LEN`).
const MAX_RUN_NAME: usize = protocol::ids::MAX_RUN_ID_LEN;

/// One cell of the grid, laid out from the grid file.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Position in the grid's order (tasks, then methods, then seeds): the SLURM array index.
    pub index: usize,
    pub task: String,
    pub method: String,
    pub seed: u64,
    /// The task's learner config.
    pub config: PathBuf,
    /// `run.total_env_steps`.
    pub budget: u64,
    /// `runs/<grid>/<task>/<method>/seed-<n>/`.
    pub dir: PathBuf,
}

impl Cell {
    /// `task/method/seed-n`, how cells are named in messages.
    pub fn id(&self) -> String {
        format!("{}/{}/seed-{}", self.task, self.method, self.seed)
    }
}

/// The cells of `grid` with their folders under `runs_dir`, in the grid's order
/// ([`super::spec::GridFile::order`]).
pub fn cells(grid: &Grid, runs_dir: &Path) -> Vec<Cell> {
    let root = grid.dir(runs_dir);
    let (tasks, methods, seeds) = (grid.file.tasks.len(), grid.file.methods.len(), grid.file.seeds.len());
    let mut out = Vec::with_capacity(tasks * methods * seeds);
    for i in 0..tasks * methods * seeds {
        let (t, m, s) = match grid.file.order {
            CellOrder::TaskMajor => (i / (methods * seeds), i / seeds % methods, i % seeds),
            CellOrder::SeedMajor => (i % (tasks * methods) / methods, i % methods, i / (tasks * methods)),
        };
        let (task, method, seed) = (&grid.file.tasks[t], &grid.file.methods[m], grid.file.seeds[s]);
        out.push(Cell {
            index: i,
            task: task.name.clone(),
            method: method.name.clone(),
            seed,
            config: grid.task_configs[t].clone(),
            budget: task.budget,
            dir: root.join(&task.name).join(&method.name).join(format!("seed-{seed}")),
        });
    }
    out
}

/// The cell named `task/method/seed-n` (or `task/method/n`).
pub fn find_cell<'a>(cells: &'a [Cell], id: &str) -> Option<&'a Cell> {
    let mut parts = id.trim_matches('/').split('/');
    let (task, method, seed) = (parts.next()?, parts.next()?, parts.next()?);
    if parts.next().is_some() {
        return None;
    }
    let seed: u64 = seed.strip_prefix("seed-").unwrap_or(seed).parse().ok()?;
    cells.iter().find(|c| c.task == task && c.method == method && c.seed == seed)
}

/// The schedule overrides a budget of `steps` gets for `representation` with chunks of
/// `acr.k` = `k` (see the module docs): [`crate::budget::derive`] with the grid's cap on the
/// random steps, as `--set` overrides.
pub fn derive_schedule(steps: u64, representation: RepresentationKind, k: usize) -> Vec<String> {
    budget::derive(steps, representation, k, PAPER_RANDOM_STEPS).iter().map(budget::Derived::to_override).collect()
}

/// A run name for the cell in `dir`: readable, at most the learner's 40 characters, and
/// different for every cell folder on this machine (a hash of its absolute path), so that
/// cells running at once never share iceoryx2 services. A cell that has run keeps the name
/// its config.toml holds (a resume must keep it; the folder may have moved).
pub fn run_name(grid: &str, cell: &Cell) -> String {
    let absolute = std::path::absolute(&cell.dir).unwrap_or_else(|_| cell.dir.clone());
    let hash = protocol::ids::fnv1a64(absolute.to_string_lossy().as_bytes());
    let readable: String = format!("{grid}-{}-{}", cell.task, cell.method)
        .chars()
        .map(|c| c.to_ascii_lowercase())
        .map(|c| if c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-' { c } else { '-' })
        .take(MAX_RUN_NAME - 17)
        .collect();
    format!("{}-{hash:016x}", readable.trim_end_matches('-'))
}

/// A cell with everything needed to start its learner.
#[derive(Debug, Clone)]
pub struct ResolvedCell {
    pub cell: Cell,
    /// `run.name` of its learner.
    pub run_name: String,
    /// Every `--set` override, in order (see the module docs), `run.name` included.
    pub overrides: Vec<String>,
    /// The config the learner resolved from them (`--check`'s output, TOML).
    pub resolved: toml::Table,
}

impl ResolvedCell {
    /// `run.env` of the resolved config.
    pub fn env(&self) -> &str {
        self.resolved.get("run").and_then(|r| r.get("env")).and_then(|e| e.as_str()).unwrap_or("")
    }
}

/// The learner binary and how to ask it about configs.
#[derive(Debug, Clone)]
pub struct Learner {
    pub path: PathBuf,
}

impl Learner {
    /// `learner --config F --set … --check`: the resolved config, or the learner's own error.
    pub fn check(&self, config: &Path, overrides: &[String]) -> anyhow::Result<toml::Table> {
        let mut cmd = Command::new(&self.path);
        cmd.arg("--config").arg(config).arg("--check");
        for set in overrides {
            cmd.arg("--set").arg(set);
        }
        let out = cmd.output().with_context(|| format!("cannot start the learner {}", self.path.display()))?;
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            let err = err.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").trim();
            let err = err.strip_prefix("error: ").unwrap_or(err);
            anyhow::bail!("the learner refuses its config ({}): {err}", out.status);
        }
        let text = String::from_utf8_lossy(&out.stdout);
        text.parse::<toml::Table>().context("the learner's --check output is not TOML")
    }
}

/// `run.representation` and `acr.k` of a resolved config.
fn representation_and_k(resolved: &toml::Table) -> anyhow::Result<(RepresentationKind, usize)> {
    let representation = resolved
        .get("run")
        .and_then(|r| r.get("representation"))
        .cloned()
        .context("the resolved config has no run.representation")?;
    let representation: RepresentationKind =
        representation.try_into().context("the resolved config's run.representation")?;
    let k = resolved.get("acr").and_then(|a| a.get("k")).and_then(|k| k.as_integer()).unwrap_or(4);
    Ok((representation, k.max(1) as usize))
}

/// Resolves `selected` cells of `grid` with the learner: validates each (an error names the
/// cell and quotes the learner), derives its schedule and fixes its run name. The checks run
/// on a few threads (each is a short learner process). `existing_name` gives a cell's run name
/// when it already has one (its config.toml).
pub fn resolve(
    grid: &Grid,
    learner: &Learner,
    selected: &[Cell],
    existing_name: impl Fn(&Cell) -> Option<String> + Sync,
) -> anyhow::Result<Vec<ResolvedCell>> {
    let f = &grid.file;
    let user_overrides = |cell: &Cell| -> Vec<String> {
        let task = f.tasks.iter().find(|t| t.name == cell.task).expect("the cell's task is in the grid");
        let method = f.methods.iter().find(|m| m.name == cell.method).expect("the cell's method is in the grid");
        f.overrides.iter().chain(&task.overrides).chain(&method.overrides).cloned().collect()
    };
    let resolve_one = |cell: &Cell| -> anyhow::Result<ResolvedCell> {
        let user = user_overrides(cell);
        let mut overrides = Vec::new();
        if f.schedule_from_budget {
            // The chunk length and representation come from the config as the user set it.
            let first = learner.check(&cell.config, &user)?;
            let (representation, k) = representation_and_k(&first)?;
            overrides.extend(derive_schedule(cell.budget, representation, k));
        } else {
            // The task configs' schedule as written: the learner derives nothing either.
            overrides.push("schedule.from_budget=false".to_string());
        }
        overrides.extend(user);
        let name = existing_name(cell).unwrap_or_else(|| run_name(&f.name, cell));
        overrides.push(format!("run.seed={}", cell.seed));
        overrides.push(format!("run.total_env_steps={}", cell.budget));
        overrides.push(format!("run.name={name}"));
        let resolved = learner.check(&cell.config, &overrides)?;
        Ok(ResolvedCell { cell: cell.clone(), run_name: name, overrides, resolved })
    };
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()).clamp(1, 8);
    let chunk = selected.len().div_ceil(threads).max(1);
    let results: Vec<anyhow::Result<ResolvedCell>> = std::thread::scope(|scope| {
        let handles: Vec<_> = selected
            .chunks(chunk)
            .map(|part| scope.spawn(move || part.iter().map(&resolve_one).collect::<Vec<_>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("a config check thread panicked")).collect()
    });
    results
        .into_iter()
        .zip(selected)
        .map(|(r, cell)| {
            r.with_context(|| format!("grid {}: cell {} (config {})", grid.path.display(), cell.id(), cell.config.display()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_derived_schedule_gives_the_quickstart_at_60k_and_the_paper_at_300k() {
        // deploy/configs/quickstart.toml at its old 60k budget: 5000 random chunks of 4, 3000
        // pre-training steps, range batch 2000.
        assert_eq!(
            derive_schedule(60_000, RepresentationKind::Acr, 4),
            vec![
                "schedule.random_chunks=5000",
                "schedule.eval_interval=3000",
                "acr.pretrain_encoder_steps=3000",
                "acr.pretrain_decoder_steps=3000",
                "acr.range_batch_size=2000",
            ]
        );
        // The paper's: 10^4 chunks of 4, T_E = T_D = 10^4, evaluation every 5000.
        let paper = derive_schedule(300_000, RepresentationKind::Acr, 4);
        assert_eq!(paper[0], "schedule.random_chunks=10000");
        assert_eq!(paper[1], "schedule.eval_interval=5000");
        assert_eq!(paper[2], "acr.pretrain_encoder_steps=10000");
        assert_eq!(paper[4], "acr.range_batch_size=10000");
        // The grid caps every method's random steps at 40000, thrower's k = 8 too.
        assert_eq!(derive_schedule(1_000_000, RepresentationKind::Acr, 8)[0], "schedule.random_chunks=5000");
    }

    #[test]
    fn every_method_gets_the_same_random_steps() {
        // Plain TD3 (chunks of one step) collects as many random steps as ACR with k = 8.
        assert_eq!(
            derive_schedule(30_000, RepresentationKind::Identity, 4),
            vec!["schedule.random_chunks=10000", "schedule.eval_interval=1500"]
        );
        assert_eq!(derive_schedule(30_000, RepresentationKind::Acr, 8)[0], "schedule.random_chunks=1250");
        assert_eq!(derive_schedule(30_000, RepresentationKind::Chunks, 8), vec!["schedule.random_chunks=1250", "schedule.eval_interval=1500"]);
        // Tiny budgets keep at least two chunks and the floors.
        let tiny = derive_schedule(10, RepresentationKind::Acr, 4);
        assert_eq!(tiny[0], "schedule.random_chunks=2");
        assert_eq!(tiny[1], "schedule.eval_interval=1000");
        assert_eq!(tiny[2], "acr.pretrain_encoder_steps=500");
    }

    #[test]
    fn the_representation_and_k_are_read_from_a_resolved_config() {
        let table: toml::Table = "[run]\nrepresentation = \"identity\"\n[acr]\nk = 8\n".parse().unwrap();
        assert_eq!(representation_and_k(&table).unwrap(), (RepresentationKind::Identity, 8));
        let table: toml::Table = "[run]\nrepresentation = \"dyne\"\n".parse().unwrap();
        assert_eq!(representation_and_k(&table).unwrap(), (RepresentationKind::Dyne, 4));
        let table: toml::Table = "[run]\nrepresentation = \"acrr\"\n".parse().unwrap();
        assert!(representation_and_k(&table).is_err());
    }

    fn cell(dir: &str, task: &str, method: &str, seed: u64) -> Cell {
        Cell {
            index: 0,
            task: task.into(),
            method: method.into(),
            seed,
            config: PathBuf::new(),
            budget: 1,
            dir: PathBuf::from(dir),
        }
    }

    #[test]
    fn run_names_are_valid_run_ids_and_differ_per_folder() {
        let a = run_name("rq1-td3", &cell("/r/rq1-td3/maze-ultra/acr-td3-no-periodic/seed-0", "maze-ultra", "acr-td3-no-periodic", 0));
        let b = run_name("rq1-td3", &cell("/r/rq1-td3/maze-ultra/acr-td3-no-periodic/seed-1", "maze-ultra", "acr-td3-no-periodic", 1));
        let c = run_name("rq1-td3", &cell("/other/rq1-td3/maze-ultra/acr-td3-no-periodic/seed-0", "maze-ultra", "acr-td3-no-periodic", 0));
        for name in [&a, &b, &c] {
            assert!(protocol::RunId::new(name.clone()).is_ok(), "{name}");
        }
        assert!(a.starts_with("rq1-td3-maze-ultra-"), "{a}");
        assert_ne!(a, b);
        assert_ne!(a, c);
        let upper = run_name("G.x", &cell("/x", "T_1", "M", 0));
        assert!(protocol::RunId::new(upper.clone()).is_ok(), "{upper}");
    }

    #[test]
    fn cells_are_found_by_name() {
        let cells = vec![cell("/a", "pusher", "td3", 0), cell("/b", "pusher", "td3", 1)];
        assert_eq!(find_cell(&cells, "pusher/td3/seed-1").map(|c| &c.dir), Some(&PathBuf::from("/b")));
        assert_eq!(find_cell(&cells, "pusher/td3/0").map(|c| &c.dir), Some(&PathBuf::from("/a")));
        assert!(find_cell(&cells, "pusher/td3/seed-2").is_none());
        assert!(find_cell(&cells, "pusher/td3").is_none());
    }
}
