//! The grid file: what an experiment is made of (tasks, methods, seeds, budgets), read and
//! checked without starting anything. `deploy/experiments/README.md` documents every field.
//!
//! ```toml
//! name = "rq1-td3"
//! seeds = [0, 1, 2]
//! overrides = ["schedule.eval_episodes=10"]      # every cell
//!
//! [[tasks]]
//! name = "reacher-vertical"                       # config: <configs>/reacher-vertical.toml
//! budget = 100000                                 # run.total_env_steps
//!
//! [[methods]]
//! name = "acr-td3"
//! overrides = ['run.representation="acr"']
//! ```
//!
//! Checks done here (each error names the file and the field): unknown fields, names usable as
//! folder names and unique, at least one seed, task and method, seeds unique, budgets positive,
//! every override of the `section.field=value` form and none of the three fields the grid itself
//! sets per cell (`run.name`, `run.seed`, `run.total_env_steps`), colours as `#rrggbb`, task
//! configs that exist. Whether the learner accepts each cell's config is checked by
//! [`super::plan`], which asks the learner binary.

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Why a grid file cannot be used. Every variant names the file; `Field` names the field too.
#[derive(Debug, thiserror::Error)]
pub enum GridFileError {
    #[error("cannot read grid file {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("grid file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("grid file {path}: field `{field}`: {message}")]
    Field { path: PathBuf, field: String, message: String },
}

/// The fields of a cell's config that the grid sets itself; overrides may not set them.
pub const GRID_OWNED_FIELDS: [(&str, &str); 3] = [
    ("run.name", "each cell gets a run name of its own"),
    ("run.seed", "set the seeds with `seeds`"),
    ("run.total_env_steps", "set the budget with the task's `budget`"),
];

/// A grid file as written.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridFile {
    /// The grid's name: its folder under the runs folder (`runs/<name>/`).
    pub name: String,
    /// One line on what the grid is for (shown in the report).
    #[serde(default)]
    pub description: Option<String>,
    /// Seeds of every task and method (`run.seed`).
    pub seeds: Vec<u64>,
    /// Folder of the task configs (`<configs>/<task>.toml`), relative to the grid file's
    /// folder. Default `../configs`: `deploy/experiments/` beside `deploy/configs/`.
    #[serde(default = "default_configs")]
    pub configs: PathBuf,
    /// Derive stage 1's length, the pre-training steps, the range batch and the evaluation
    /// period from each task's budget (see [`super::plan::derive_schedule`]). Default true.
    #[serde(default = "yes")]
    pub schedule_from_budget: bool,
    /// Episodes of the zero-action and the random policy in the report (default 100).
    #[serde(default = "default_baseline_episodes")]
    pub baseline_episodes: u64,
    /// Seed of those episodes (default 0).
    #[serde(default)]
    pub baseline_seed: u64,
    /// `--set` overrides of every cell, applied before the task's and the method's.
    #[serde(default)]
    pub overrides: Vec<String>,
    /// The order the cells run in (and their SLURM array indices): `"task-major"` (default:
    /// every seed of a task's first method, then its next method, then the next task) or
    /// `"seed-major"` (seed by seed: every task and method on the first seed before any runs on
    /// the second), so that a grid stopped part-way has covered every task.
    #[serde(default)]
    pub order: CellOrder,
    /// The tasks, in the order of the report and the figures.
    pub tasks: Vec<TaskSpec>,
    /// The methods, in the order of the report and the figures.
    pub methods: Vec<MethodSpec>,
}

/// The order of a grid's cells ([`GridFile::order`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CellOrder {
    /// Task, then method, then seed.
    #[default]
    TaskMajor,
    /// Seed, then task, then method.
    SeedMajor,
}

/// One task of the grid.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// The task's name: its folder in the grid and, by default, its config's file name.
    pub name: String,
    /// The task's learner config, relative to the grid file's folder. Default
    /// `<configs>/<name>.toml`.
    #[serde(default)]
    pub config: Option<PathBuf>,
    /// Environment steps of every run of this task (`run.total_env_steps`, stage 1 included).
    pub budget: u64,
    /// `--set` overrides of this task's cells, after the grid's.
    #[serde(default)]
    pub overrides: Vec<String>,
}

/// One method: a named set of overrides on the task configs.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodSpec {
    /// The method's name: its folder in each task and its name in the report (`acr-td3`).
    pub name: String,
    /// Its name in figure legends (default: `name`).
    #[serde(default)]
    pub label: Option<String>,
    /// Its colour in every figure, `#rrggbb` (default: a fixed colour for the method's name).
    #[serde(default)]
    pub color: Option<String>,
    /// `--set` overrides of this method's cells, applied last.
    #[serde(default)]
    pub overrides: Vec<String>,
}

fn default_configs() -> PathBuf {
    PathBuf::from("../configs")
}
fn yes() -> bool {
    true
}
fn default_baseline_episodes() -> u64 {
    100
}

/// A grid file read and checked, with its paths resolved.
#[derive(Debug, Clone)]
pub struct Grid {
    /// The file it was read from.
    pub path: PathBuf,
    pub file: GridFile,
    /// Each task's config file, resolved (same order as `file.tasks`).
    pub task_configs: Vec<PathBuf>,
}

impl Grid {
    /// Reads and checks the grid file at `path` (see the module docs for what is checked).
    pub fn load(path: &Path) -> Result<Self, GridFileError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| GridFileError::Read { path: path.to_path_buf(), source })?;
        Self::from_toml(&text, path)
    }

    /// Parses and checks grid file text; `path` names it in errors and anchors relative paths.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, GridFileError> {
        let de = toml::Deserializer::parse(text)
            .map_err(|e| GridFileError::Parse { path: path.to_path_buf(), message: e.message().to_string() })?;
        let file: GridFile = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            GridFileError::Field { path: path.to_path_buf(), field, message: e.into_inner().message().to_string() }
        })?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let base = if base.as_os_str().is_empty() { PathBuf::from(".") } else { base };
        let configs = base.join(&file.configs);
        let task_configs = file
            .tasks
            .iter()
            .map(|t| match &t.config {
                Some(config) => base.join(config),
                None => configs.join(format!("{}.toml", t.name)),
            })
            .collect();
        let grid = Self { path: path.to_path_buf(), file, task_configs };
        grid.check()?;
        Ok(grid)
    }

    fn field(&self, field: impl Into<String>, message: impl Into<String>) -> GridFileError {
        GridFileError::Field { path: self.path.clone(), field: field.into(), message: message.into() }
    }

    fn check(&self) -> Result<(), GridFileError> {
        let f = &self.file;
        check_name(&f.name).map_err(|m| self.field("name", m))?;
        if f.seeds.is_empty() {
            return Err(self.field("seeds", "expected at least one seed, found none"));
        }
        for (i, seed) in f.seeds.iter().enumerate() {
            if f.seeds[..i].contains(seed) {
                return Err(self.field(format!("seeds[{i}]"), format!("seed {seed} is listed twice")));
            }
        }
        if f.baseline_episodes == 0 {
            return Err(self.field("baseline_episodes", "expected at least 1 episode, found 0"));
        }
        check_overrides(&f.overrides).map_err(|(i, m)| self.field(format!("overrides[{i}]"), m))?;
        if f.tasks.is_empty() {
            return Err(self.field("tasks", "expected at least one [[tasks]] entry, found none"));
        }
        for (i, task) in f.tasks.iter().enumerate() {
            check_name(&task.name).map_err(|m| self.field(format!("tasks[{i}].name"), m))?;
            if f.tasks[..i].iter().any(|t| t.name == task.name) {
                return Err(self.field(format!("tasks[{i}].name"), format!("task `{}` is listed twice", task.name)));
            }
            if task.budget == 0 {
                return Err(self.field(format!("tasks[{i}].budget"), "expected a positive number of environment steps, found 0"));
            }
            check_overrides(&task.overrides).map_err(|(j, m)| self.field(format!("tasks[{i}].overrides[{j}]"), m))?;
            let config = &self.task_configs[i];
            if !config.is_file() {
                let which = if task.config.is_some() { format!("tasks[{i}].config") } else { format!("tasks[{i}].name") };
                return Err(self.field(
                    which,
                    format!("expected the task config {}, found no such file", config.display()),
                ));
            }
        }
        if f.methods.is_empty() {
            return Err(self.field("methods", "expected at least one [[methods]] entry, found none"));
        }
        for (i, method) in f.methods.iter().enumerate() {
            check_name(&method.name).map_err(|m| self.field(format!("methods[{i}].name"), m))?;
            if f.methods[..i].iter().any(|m| m.name == method.name) {
                return Err(self.field(format!("methods[{i}].name"), format!("method `{}` is listed twice", method.name)));
            }
            if let Some(color) = &method.color {
                parse_color(color).ok_or_else(|| {
                    self.field(format!("methods[{i}].color"), format!("expected a colour like \"#d62728\", found {color:?}"))
                })?;
            }
            check_overrides(&method.overrides).map_err(|(j, m)| self.field(format!("methods[{i}].overrides[{j}]"), m))?;
        }
        Ok(())
    }

    /// The grid's folder under `runs_dir`.
    pub fn dir(&self, runs_dir: &Path) -> PathBuf {
        runs_dir.join(&self.file.name)
    }

    /// The legend label of a method.
    pub fn label<'a>(&'a self, method: &'a MethodSpec) -> &'a str {
        method.label.as_deref().unwrap_or(&method.name)
    }
}

/// Names become folder names: `[A-Za-z0-9]` first, then `[A-Za-z0-9._-]`, at most 64.
fn check_name(name: &str) -> Result<(), String> {
    let ok_first = name.chars().next().is_some_and(|c| c.is_ascii_alphanumeric());
    let ok_rest = name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if !ok_first || !ok_rest || name.len() > 64 {
        return Err(format!(
            "expected a name of 1 to 64 letters, digits, `.`, `_` or `-` starting with a letter or digit (it names a folder), found {name:?}"
        ));
    }
    Ok(())
}

/// Each override is `section.field=value` and sets none of [`GRID_OWNED_FIELDS`].
fn check_overrides(overrides: &[String]) -> Result<(), (usize, String)> {
    for (i, arg) in overrides.iter().enumerate() {
        let Some((key, _)) = arg.split_once('=') else {
            return Err((i, format!("expected `section.field=value`, found {arg:?}")));
        };
        let key = key.trim();
        if key.split('.').count() < 2 || key.split('.').any(str::is_empty) {
            return Err((i, format!("expected a dotted field name like `replay.batch_size` before `=`, found {key:?}")));
        }
        if let Some((old, new, when)) = crate::config::MOVED.iter().find(|(old, ..)| *old == key) {
            return Err((i, format!("{}, found {arg:?}", crate::config::moved_message(old, new, when))));
        }
        if let Some((_, why)) = GRID_OWNED_FIELDS.iter().find(|(f, _)| *f == key) {
            return Err((i, format!("`{key}` is set by the grid for every cell ({why}), found {arg:?}")));
        }
    }
    Ok(())
}

/// `#rrggbb` as bytes.
pub fn parse_color(text: &str) -> Option<(u8, u8, u8)> {
    let hex = text.strip_prefix('#')?;
    if hex.len() != 6 || !hex.chars().all(|c| c.is_ascii_hexdigit()) {
        return None;
    }
    let byte = |i: usize| u8::from_str_radix(&hex[i..i + 2], 16).ok();
    Some((byte(0)?, byte(2)?, byte(4)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid folder with a task config `reacher-vertical.toml` in `configs/`.
    struct Dir(PathBuf);
    impl Dir {
        fn new(tag: &str) -> Self {
            let dir = std::env::temp_dir().join(format!("acr-grid-spec-{tag}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(dir.join("configs")).unwrap();
            std::fs::create_dir_all(dir.join("experiments")).unwrap();
            std::fs::write(dir.join("configs/reacher-vertical.toml"), "[run]\nenv = \"reacher-vertical\"\n").unwrap();
            Self(dir)
        }
        fn grid(&self, text: &str) -> Result<Grid, GridFileError> {
            Grid::from_toml(text, &self.0.join("experiments/g.toml"))
        }
    }
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    const GOOD: &str = r##"
name = "g"
seeds = [0, 1]
overrides = ["policy.hidden=32"]
[[tasks]]
name = "reacher-vertical"
budget = 3000
[[methods]]
name = "acr-td3"
overrides = ['run.representation="acr"']
[[methods]]
name = "td3"
label = "TD3"
color = "#1f77b4"
overrides = ['run.representation="identity"']
"##;

    #[test]
    fn seed_major_order_covers_every_task_and_method_before_the_next_seed() {
        let dir = Dir::new("order");
        std::fs::write(dir.0.join("configs/pusher.toml"), "[run]\nenv = \"pusher\"\n").unwrap();
        let two_tasks = GOOD.replace("[[methods]]\nname = \"acr-td3\"", "[[tasks]]\nname = \"pusher\"\nbudget = 5000\n[[methods]]\nname = \"acr-td3\"");
        let names = |text: &str| {
            let grid = dir.grid(text).unwrap();
            let cells = super::super::plan::cells(&grid, Path::new("/runs"));
            assert!(cells.iter().enumerate().all(|(i, c)| c.index == i));
            cells.iter().map(|c| format!("{}/{}/{}", c.task, c.method, c.seed)).collect::<Vec<_>>()
        };
        let task_major = names(&two_tasks);
        assert_eq!(task_major[..3], ["reacher-vertical/acr-td3/0", "reacher-vertical/acr-td3/1", "reacher-vertical/td3/0"]);
        assert_eq!(task_major[7], "pusher/td3/1");
        let seed_major = names(&format!("order = \"seed-major\"\n{two_tasks}"));
        assert_eq!(
            seed_major,
            [
                "reacher-vertical/acr-td3/0", "reacher-vertical/td3/0", "pusher/acr-td3/0", "pusher/td3/0",
                "reacher-vertical/acr-td3/1", "reacher-vertical/td3/1", "pusher/acr-td3/1", "pusher/td3/1",
            ]
        );
        let mut sorted = seed_major.clone();
        sorted.sort();
        let mut expected = task_major.clone();
        expected.sort();
        assert_eq!(sorted, expected, "the same cells in another order");
        let err = message(dir.grid(&format!("order = \"random\"\n{GOOD}")).unwrap_err());
        assert!(err.contains("order"), "{err}");
    }

    fn message(err: GridFileError) -> String {
        err.to_string()
    }

    #[test]
    fn a_good_grid_reads_with_its_defaults_and_resolves_the_task_config() {
        let dir = Dir::new("good");
        let grid = dir.grid(GOOD).unwrap();
        assert_eq!(grid.file.seeds, vec![0, 1]);
        assert!(grid.file.schedule_from_budget);
        assert_eq!(grid.file.baseline_episodes, 100);
        assert_eq!(grid.task_configs[0], dir.0.join("experiments/../configs/reacher-vertical.toml"));
        assert_eq!(grid.label(&grid.file.methods[0]), "acr-td3");
        assert_eq!(grid.label(&grid.file.methods[1]), "TD3");
    }

    #[test]
    fn errors_name_the_field() {
        let dir = Dir::new("errors");
        let cases: &[(&str, &str, &str)] = &[
            ("budget = 3000", "budgte = 3000", "tasks[0]"),
            ("seeds = [0, 1]", "seeds = [0, 0]", "field `seeds[1]`"),
            ("seeds = [0, 1]", "seeds = []", "field `seeds`"),
            ("budget = 3000", "budget = 0", "field `tasks[0].budget`"),
            ("name = \"g\"", "name = \"a/b\"", "field `name`"),
            ("overrides = [\"policy.hidden=32\"]", "overrides = [\"policy.hidden\"]", "field `overrides[0]`"),
            ("overrides = [\"policy.hidden=32\"]", "overrides = [\"run.seed=3\"]", "set the seeds with `seeds`"),
            ("overrides = [\"policy.hidden=32\"]", "overrides = [\"td3.hidden=32\"]", "`td3.hidden` moved to `policy.hidden` (issue 34)"),
            ("\"#1f77b4\"", "\"blue\"", "field `methods[1].color`"),
            ("name = \"td3\"", "name = \"acr-td3\"", "method `acr-td3` is listed twice"),
            ("name = \"reacher-vertical\"", "name = \"pusher\"", "field `tasks[0].name`: expected the task config"),
        ];
        for (from, to, expected) in cases {
            assert!(GOOD.contains(from), "{from}");
            let err = message(dir.grid(&GOOD.replacen(from, to, 1)).unwrap_err());
            assert!(err.contains(expected), "{to}: expected {expected:?} in: {err}");
            assert!(err.contains("g.toml"), "the file is named: {err}");
        }
    }

    #[test]
    fn an_unknown_field_is_an_error_that_names_it() {
        let dir = Dir::new("unknown");
        let err = message(dir.grid(&format!("{GOOD}\n[[methods]]\nname = \"x\"\nsets = []\n")).unwrap_err());
        assert!(err.contains("methods[2]") && err.contains("sets"), "{err}");
    }

    #[test]
    fn colours_parse_as_hex_triples() {
        assert_eq!(parse_color("#d62728"), Some((0xd6, 0x27, 0x28)));
        assert_eq!(parse_color("d62728"), None);
        assert_eq!(parse_color("#d6272"), None);
        assert_eq!(parse_color("#gg2728"), None);
    }
}
