//! `cargo bench -p learner --bench learning`: the learning benchmark of issue 7, the way the
//! paper's figure 3 shows its results. ACR-TD3 (`run.representation = "acr"`) and plain TD3 on
//! raw actions (`"identity"`) train on each task for a fixed budget of environment steps and a
//! few seeds; their evaluation returns (mean over `schedule.eval_episodes` episodes without
//! exploration noise, taken every `schedule.eval_interval` steps) are set against the all-zero
//! and the uniform-random policy on the same task. It prints a table, then one JSON line
//! `{"bench":"learning",...}`, and writes `learning.png` (one panel per task: mean ± one
//! standard deviation over seeds, per method; dashed lines for the two fixed policies) and
//! `learning.json` (every run's raw curve, its overrides and summary, and the aggregates).
//!
//! It is a benchmark, not a test: nothing is asserted, the figures are what they are. Each run
//! is the real release `learner` (which starts its own 2 actor processes), one run at a time,
//! because the machine has 2 cores. Build the binaries first: `cargo build --release --bins`.
//!
//! # Settings (environment variables)
//! | variable | default | what |
//! |---|---|---|
//! | `ACR_LEARN_STEPS` | 100000 | `run.total_env_steps` of every run, stage 1 included |
//! | `ACR_LEARN_SEEDS` | 3 | seeds 0..N per task and method |
//! | `ACR_LEARN_TASKS` | `reacher-vertical,pusher` | tasks; each takes `deploy/configs/<task>.toml` |
//! | `ACR_LEARN_METHODS` | `acr,identity` | which methods run |
//! | `ACR_LEARN_EVAL_EPISODES` | 10 | `schedule.eval_episodes` (the paper: 10) |
//! | `ACR_LEARN_BASELINE_EPISODES` | 100 | episodes of the zero and random policies |
//! | `ACR_LEARN_OUT` | `<target>/learning` | output folder (a relative path is taken from the current directory, which under `cargo bench` is `learner/`) |
//!
//! # Deviations and decisions
//! The task configs hold the paper's settings for 500k (reacher-vertical) or 1M (pusher) steps;
//! a benchmark budget `T` is far shorter, so stage 1 and the evaluation period shrink with it.
//! The rules are chosen so that at `T` = 60k they give `deploy/configs/quickstart.toml`'s
//! values and at `T` ≥ 200k the paper's; every run prints its overrides, and they are kept
//! in `learning.json`:
//! - random steps before learning: `clamp(T / 3, ·, 40000)` environment steps, the same for
//!   both methods so the comparison is fair (ACR: that many divided by `k` chunks of `D_r`;
//!   TD3, whose chunks are single steps, that many random steps copied into its buffer, as the
//!   official TD3 does with its start-up steps). At 40000 this is the paper's 10^4 chunks of 4.
//! - pre-training (`T_E` = `T_D`, ACR only): `clamp(T / 20, 500, 10000)` steps.
//! - range batch (ACR only): `clamp(T / 30, 1000, 10000)` chunks.
//! - evaluation period `E`: `clamp(T / 20, 1000, 5000)` environment steps.
//! - curves are aligned across seeds by evaluation index (the i-th evaluation of every seed
//!   falls within a few steps of the same count, since evaluations are triggered by the step
//!   count); the x of a point is the seeds' mean step count; a method's curve has as many
//!   points as its shortest seed. The standard deviation is the sample one (n − 1) over
//!   seeds, 0 with one seed.
//! - "final" is each seed's last evaluation (the one the learner runs when the budget is
//!   spent), mean ± std over seeds; "best" is the highest point of the mean curve.
//! - the zero and random policies are evaluated with `actor --rollout` for
//!   `ACR_LEARN_BASELINE_EPISODES` episodes at seed 0, their std is over episodes.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use plotters::prelude::*;
use plotters::style::FontStyle;
use serde_json::{Value, json};

/// DejaVu Sans (see `assets/LICENSE`): plotters' bitmap backend has no system fonts here.
const FONT: &[u8] = include_bytes!("assets/DejaVuSans.ttf");

/// The paper's stage 1 at full scale: 10^4 random chunks of k = 4 steps.
const PAPER_RANDOM_STEPS: u64 = 40_000;

struct Settings {
    steps: u64,
    seeds: u64,
    tasks: Vec<String>,
    methods: Vec<String>,
    eval_episodes: u64,
    baseline_episodes: u64,
    out: PathBuf,
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> anyhow::Result<T> {
    match std::env::var(name) {
        Ok(text) => text
            .trim()
            .parse()
            .map_err(|_| anyhow::anyhow!("{name}: expected a positive integer, found {text:?}")),
        Err(_) => Ok(default),
    }
}

fn env_list(name: &str, default: &str) -> Vec<String> {
    std::env::var(name)
        .unwrap_or_else(|_| default.to_string())
        .split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect()
}

/// The stage-1 and evaluation settings a budget of `steps` gets (see the module docs).
struct Derived {
    random_steps: u64,
    pretrain_steps: u64,
    range_batch: u64,
    eval_interval: u64,
}

fn derive(steps: u64) -> Derived {
    Derived {
        random_steps: (steps / 3).min(PAPER_RANDOM_STEPS),
        pretrain_steps: (steps / 20).clamp(500, 10_000),
        range_batch: (steps / 30).clamp(1000, 10_000),
        eval_interval: (steps / 20).clamp(1000, 5000),
    }
}

fn method_label(method: &str) -> &'static str {
    match method {
        "acr" => "ACR-TD3",
        _ => "TD3",
    }
}

/// The `--set` overrides of one run.
fn overrides(s: &Settings, d: &Derived, k: u64, method: &str, seed: u64, name: &str) -> Vec<String> {
    let mut sets = vec![
        format!("run.name={name}"),
        format!("run.seed={seed}"),
        format!("run.total_env_steps={}", s.steps),
        format!("run.representation={method}"),
        format!("schedule.eval_interval={}", d.eval_interval),
        format!("schedule.eval_episodes={}", s.eval_episodes),
    ];
    if method == "acr" {
        sets.push(format!("schedule.random_chunks={}", (d.random_steps / k).max(2)));
        sets.push(format!("acr.pretrain_encoder_steps={}", d.pretrain_steps));
        sets.push(format!("acr.pretrain_decoder_steps={}", d.pretrain_steps));
        sets.push(format!("acr.range_batch_size={}", d.range_batch));
    } else {
        // Identity chunks are single steps (k = 1).
        sets.push(format!("schedule.random_chunks={}", d.random_steps.max(2)));
    }
    sets
}

/// `acr.k` of a task config (4 where the file does not say, the config's default).
fn chunk_len(config: &Path) -> anyhow::Result<u64> {
    let text = std::fs::read_to_string(config)
        .map_err(|e| anyhow::anyhow!("cannot read the task config {}: {e}", config.display()))?;
    let value: toml::Value =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("task config {} is not TOML: {e}", config.display()))?;
    Ok(value.get("acr").and_then(|a| a.get("k")).and_then(|k| k.as_integer()).unwrap_or(4) as u64)
}

struct RunResult {
    /// `(env_steps, eval_return, eval_return_std over episodes)`, in order.
    curve: Vec<(f64, f64, f64)>,
    summary: Value,
    wall_s: f64,
}

fn run_learner(learner: &Path, config: &Path, run_dir: &Path, sets: &[String]) -> anyhow::Result<RunResult> {
    // The learner appends to an existing metrics.jsonl: start every run in an empty folder
    // (this folder is the benchmark's own, under ACR_LEARN_OUT/runs/).
    if run_dir.exists() {
        std::fs::remove_dir_all(run_dir)
            .map_err(|e| anyhow::anyhow!("cannot clear the previous run folder {}: {e}", run_dir.display()))?;
    }
    std::fs::create_dir_all(run_dir)?;
    let log_path = run_dir.join("learner.log");
    let log = std::fs::File::create(&log_path)?;
    let mut cmd = Command::new(learner);
    cmd.arg("--config").arg(config).arg("--run-dir").arg(run_dir);
    for set in sets {
        cmd.arg("--set").arg(set);
    }
    let started = Instant::now();
    let out = cmd
        .stdin(Stdio::null())
        .stderr(Stdio::from(log))
        .output()
        .map_err(|e| anyhow::anyhow!("cannot start {}: {e}", learner.display()))?;
    let wall_s = started.elapsed().as_secs_f64();
    if !out.status.success() {
        let text = std::fs::read_to_string(&log_path).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(20).collect::<Vec<_>>().into_iter().rev().collect();
        anyhow::bail!("learner exited with {} (log {}):\n{}", out.status, log_path.display(), tail.join("\n"));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("");
    let summary: Value = serde_json::from_str(last)
        .map_err(|e| anyhow::anyhow!("learner's summary line: expected JSON, found {last:?} ({e})"))?;
    let metrics = std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .map_err(|e| anyhow::anyhow!("cannot read {}/metrics.jsonl: {e}", run_dir.display()))?;
    let mut curve = Vec::new();
    for line in metrics.lines() {
        let v: Value = serde_json::from_str(line)
            .map_err(|e| anyhow::anyhow!("{}/metrics.jsonl: a line is not JSON ({e})", run_dir.display()))?;
        if let (Some(steps), Some(ret)) = (v["env_steps"].as_f64(), v["eval_return"].as_f64()) {
            curve.push((steps, ret, v["eval_return_std"].as_f64().unwrap_or(f64::NAN)));
        }
    }
    Ok(RunResult { curve, summary, wall_s })
}

/// `(mean_return, std_return)` of the zero or random policy.
fn rollout(actor: &Path, task: &str, policy: &str, episodes: u64) -> anyhow::Result<(f64, f64)> {
    let out = Command::new(actor)
        .args(["--env", task, "--rollout", policy, "--episodes", &episodes.to_string(), "--seed", "0"])
        .stderr(Stdio::null())
        .output()
        .map_err(|e| anyhow::anyhow!("cannot start {}: {e}", actor.display()))?;
    anyhow::ensure!(out.status.success(), "actor --rollout {policy} on {task} exited with {}", out.status);
    let v: Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim())
        .map_err(|e| anyhow::anyhow!("actor --rollout {policy} on {task}: expected one JSON line ({e})"))?;
    let get = |f: &str| v[f].as_f64().ok_or_else(|| anyhow::anyhow!("actor --rollout output: no field {f}"));
    Ok((get("mean_return")?, get("std_return")?))
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 { xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

/// A method's curve over seeds: `(mean env_steps, mean return, std over seeds)` per evaluation.
fn aggregate(runs: &[RunResult]) -> Vec<(f64, f64, f64)> {
    let n_points = runs.iter().map(|r| r.curve.len()).min().unwrap_or(0);
    (0..n_points)
        .map(|i| {
            let steps: Vec<f64> = runs.iter().map(|r| r.curve[i].0).collect();
            let rets: Vec<f64> = runs.iter().map(|r| r.curve[i].1).collect();
            let (m, s) = mean_std(&rets);
            (mean_std(&steps).0, m, s)
        })
        .collect()
}

struct TaskResult {
    task: String,
    zero: (f64, f64),
    random: (f64, f64),
    /// Per method: its runs (one per seed) and their aggregate curve.
    methods: Vec<(String, Vec<RunResult>, Vec<(f64, f64, f64)>)>,
}

fn method_color(method: &str) -> RGBColor {
    match method {
        "acr" => RGBColor(214, 39, 40),
        _ => RGBColor(31, 119, 180),
    }
}

fn draw(path: &Path, s: &Settings, d: &Derived, results: &[TaskResult]) -> anyhow::Result<()> {
    let n = results.len().max(1) as u32;
    let root = BitMapBackend::new(path, ((720 * n).max(960), 580)).into_drawing_area();
    root.fill(&WHITE)?;
    let methods: Vec<&str> = s.methods.iter().map(|m| method_label(m)).collect();
    let title = format!("{}: evaluation return against environment steps", methods.join(" and "));
    let subtitle = format!(
        "mean ± 1 std over {} seed{}, {} environment steps per run, {} episodes per evaluation without exploration noise",
        s.seeds,
        if s.seeds == 1 { "" } else { "s" },
        s.steps,
        s.eval_episodes
    );
    let (top, body) = root.split_vertically(64);
    let (line1, line2) = top.split_vertically(34);
    line1.titled(&title, ("sans-serif", 21))?;
    line2.titled(&subtitle, ("sans-serif", 16))?;
    let panels = body.split_evenly((1, n as usize));
    for (panel, r) in panels.iter().zip(results) {
        let mut lo = r.zero.0.min(r.random.0);
        let mut hi = r.zero.0.max(r.random.0);
        let mut x_max = s.steps as f64;
        for (_, _, agg) in &r.methods {
            for &(x, m, sd) in agg {
                lo = lo.min(m - sd);
                hi = hi.max(m + sd);
                x_max = x_max.max(x);
            }
        }
        let pad = ((hi - lo) * 0.08).max(1.0);
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!("{}  (random phase {} steps, evaluation every {})", r.task, d.random_steps, d.eval_interval),
                ("sans-serif", 18),
            )
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(0f64..x_max, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .x_desc("environment steps (stage 1 included)")
            .y_desc(format!("evaluation return (mean of {} episodes)", s.eval_episodes))
            .x_label_formatter(&|x| if x % 1000.0 == 0.0 { format!("{:.0}k", x / 1000.0) } else { format!("{:.1}k", x / 1000.0) })
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()?;
        for (method, _, agg) in &r.methods {
            let color = method_color(method);
            let mut band: Vec<(f64, f64)> = agg.iter().map(|&(x, m, sd)| (x, m + sd)).collect();
            band.extend(agg.iter().rev().map(|&(x, m, sd)| (x, m - sd)));
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled())))?;
            chart
                .draw_series(LineSeries::new(agg.iter().map(|&(x, m, _)| (x, m)), color.stroke_width(2)))?
                .label(method_label(method))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        for (name, (value, _), color) in
            [("zero policy", r.zero, RGBColor(60, 60, 60)), ("random policy", r.random, RGBColor(150, 150, 150))]
        {
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(0.0, value), (x_max, value)],
                    8,
                    5,
                    color.stroke_width(2),
                ))?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    // `cargo bench` passes `--bench`; this benchmark takes its settings from the environment.
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| anyhow::anyhow!("the embedded DejaVuSans.ttf is not a valid font"))?;

    // The bench binary is target/release/deps/learning-*; the binaries are in target/release.
    let exe = std::env::current_exe()?;
    let release_dir = exe.parent().and_then(|p| p.parent()).map(Path::to_path_buf).unwrap_or_default();
    let learner = release_dir.join("learner");
    let actor = release_dir.join("actor");
    for bin in [&learner, &actor] {
        anyhow::ensure!(
            bin.is_file(),
            "expected the release binary {}, found nothing: run cargo build --release --bins",
            bin.display()
        );
    }
    let target_dir = release_dir.parent().map(Path::to_path_buf).unwrap_or_default();
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/configs");

    let s = Settings {
        steps: env_or("ACR_LEARN_STEPS", 100_000u64)?,
        seeds: env_or("ACR_LEARN_SEEDS", 3u64)?,
        tasks: env_list("ACR_LEARN_TASKS", "reacher-vertical,pusher"),
        methods: env_list("ACR_LEARN_METHODS", "acr,identity"),
        eval_episodes: env_or("ACR_LEARN_EVAL_EPISODES", 10u64)?,
        baseline_episodes: env_or("ACR_LEARN_BASELINE_EPISODES", 100u64)?,
        out: std::env::var("ACR_LEARN_OUT").map(PathBuf::from).unwrap_or_else(|_| target_dir.join("learning")),
    };
    anyhow::ensure!(s.steps >= 3000, "ACR_LEARN_STEPS: expected at least 3000 steps, found {}", s.steps);
    anyhow::ensure!(s.seeds >= 1, "ACR_LEARN_SEEDS: expected at least 1, found 0");
    for m in &s.methods {
        anyhow::ensure!(m == "acr" || m == "identity", "ACR_LEARN_METHODS: expected acr or identity, found {m:?}");
    }
    let d = derive(s.steps);
    std::fs::create_dir_all(&s.out)?;

    let n_runs = s.tasks.len() as u64 * s.methods.len() as u64 * s.seeds;
    println!(
        "learning benchmark: {} steps per run, seeds 0..{}, tasks {:?}, methods {:?}, {} runs one at a time",
        s.steps,
        s.seeds,
        s.tasks,
        s.methods.iter().map(|m| method_label(m)).collect::<Vec<_>>(),
        n_runs
    );
    println!(
        "per-run overrides of the task config: random phase {} env steps (ACR: /k chunks, TD3: steps), \
         ACR pre-training T_E = T_D = {}, range batch {}, evaluation every {} steps over {} episodes; \
         zero/random policies over {} episodes",
        d.random_steps, d.pretrain_steps, d.range_batch, d.eval_interval, s.eval_episodes, s.baseline_episodes
    );

    let bench_start = Instant::now();
    let mut results = Vec::new();
    let mut run_records = Vec::new();
    let mut done = 0;
    for task in &s.tasks {
        let config = configs.join(format!("{task}.toml"));
        anyhow::ensure!(config.is_file(), "ACR_LEARN_TASKS: no task config {} for {task:?}", config.display());
        let k = chunk_len(&config)?;
        let zero = rollout(&actor, task, "zero", s.baseline_episodes)?;
        let random = rollout(&actor, task, "random", s.baseline_episodes)?;
        let mut methods = Vec::new();
        for method in &s.methods {
            let mut runs = Vec::new();
            for seed in 0..s.seeds {
                let short = if method == "acr" { "acr" } else { "td3" };
                let name = format!("lb-{}-{task}-{short}-s{seed}", std::process::id());
                let run_dir = s.out.join("runs").join(format!("{task}-{short}-s{seed}"));
                let sets = overrides(&s, &d, k, method, seed, &name);
                let run = run_learner(&learner, &config, &run_dir, &sets)?;
                done += 1;
                eprintln!(
                    "[{done}/{n_runs}] {task} {} seed {seed}: {} evaluations, last {:.2}, {:.0} s",
                    method_label(method),
                    run.curve.len(),
                    run.curve.last().map(|c| c.1).unwrap_or(f64::NAN),
                    run.wall_s
                );
                run_records.push(json!({
                    "task": task, "method": method, "seed": seed, "config": config, "overrides": sets,
                    "run_dir": run_dir, "wall_s": run.wall_s, "summary": run.summary,
                    "curve": run.curve.iter().map(|&(x, m, sd)| json!({"env_steps": x, "eval_return": m, "eval_return_std": sd})).collect::<Vec<_>>(),
                }));
                runs.push(run);
            }
            let agg = aggregate(&runs);
            methods.push((method.clone(), runs, agg));
        }
        results.push(TaskResult { task: task.clone(), zero, random, methods });
    }

    // The table.
    println!();
    println!(
        "{:<17} {:<8} {:>18} {:>9} {:>17} {:>17} {:>9} {:>9}",
        "task", "method", "final (mean±std)", "best", "zero policy", "random policy", "steps", "wall s"
    );
    let mut rows = Vec::new();
    for r in &results {
        for (method, runs, agg) in &r.methods {
            let finals: Vec<f64> = runs.iter().filter_map(|run| run.curve.last().map(|c| c.1)).collect();
            let (fm, fs) = mean_std(&finals);
            let best = agg.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
            let steps = mean_std(&runs.iter().filter_map(|run| run.summary["env_steps"].as_f64()).collect::<Vec<_>>()).0;
            let walls: Vec<f64> = runs.iter().map(|run| run.wall_s).collect();
            let (wall, _) = mean_std(&walls);
            println!(
                "{:<17} {:<8} {:>18} {:>9.2} {:>17} {:>17} {:>9.0} {:>9.0}",
                r.task,
                method_label(method),
                format!("{fm:.2} ± {fs:.2}"),
                best,
                format!("{:.2} ± {:.2}", r.zero.0, r.zero.1),
                format!("{:.2} ± {:.2}", r.random.0, r.random.1),
                steps,
                wall
            );
            rows.push(json!({
                "task": r.task, "method": method, "final_mean": fm, "final_std": fs, "best_mean": best,
                "zero_mean": r.zero.0, "zero_std": r.zero.1, "random_mean": r.random.0, "random_std": r.random.1,
                "env_steps": steps, "wall_s_per_run": wall, "seeds": runs.len(),
                "curve": agg.iter().map(|&(x, m, sd)| json!({"env_steps": x, "mean": m, "std": sd})).collect::<Vec<_>>(),
            }));
        }
    }
    println!(
        "final: each seed's last evaluation, mean ± sample std over seeds; best: highest point of the mean curve; \
         zero/random: mean ± std over {} episodes; wall s: mean per run",
        s.baseline_episodes
    );

    let png = s.out.join("learning.png");
    let raw = s.out.join("learning.json");
    draw(&png, &s, &d, &results)?;
    let settings = json!({
        "steps": s.steps, "seeds": s.seeds, "tasks": s.tasks, "methods": s.methods,
        "eval_episodes": s.eval_episodes, "baseline_episodes": s.baseline_episodes,
        "random_steps": d.random_steps, "pretrain_steps": d.pretrain_steps,
        "range_batch": d.range_batch, "eval_interval": d.eval_interval,
    });
    let total_s = bench_start.elapsed().as_secs_f64();
    std::fs::write(
        &raw,
        serde_json::to_string_pretty(&json!({"settings": settings, "results": rows, "runs": run_records, "total_wall_s": total_s}))?,
    )?;
    println!("wrote {} and {}", png.display(), raw.display());
    let summary_rows: Vec<Value> = rows
        .iter()
        .map(|r| {
            let mut r = r.clone();
            r.as_object_mut().unwrap().remove("curve");
            r
        })
        .collect();
    println!(
        "{}",
        json!({"bench": "learning", "settings": settings, "results": summary_rows, "total_wall_s": total_s,
               "png": png, "json": raw})
    );
    Ok(())
}
