//! The grid as a SLURM job array, for real: `deploy/slurm/local-slurm.sh start` installs
//! (apt-get, as root) and starts a single-node SLURM on this machine, `acr-grid emit-slurm`
//! writes the array script of a 2-cell grid, `sbatch --wait` runs it, and `acr-grid report`
//! reads both cells, which the runner's records show ran inside SLURM array tasks. Skipped,
//! with a message saying why, only where SLURM is not installed and cannot be installed (not
//! root, no apt-get, the install failed): `local-slurm.sh` exits 3 then.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use acr_tests::{Scratch, bin};
use serde_json::Value;

const TASK: &str = r#"
[run]
env = "reacher-vertical"

[actors]
processes = 2
envs_per_actor = 1
connect_timeout_s = 2

[schedule]
random_chunks = 500
publish_interval = 20
eval_interval = 2000
eval_episodes = 1
max_lead_steps = 200
metrics_interval_s = 0.3

[policy]
hidden = 32

[replay]
batch_size = 32
buffer_size = 10000
"#;

const GRID: &str = r#"
name = "slurm"
seeds = [0, 1]
schedule_from_budget = false
baseline_episodes = 5

[[tasks]]
name = "reacher-vertical"
config = "task.toml"
budget = 6000

[[methods]]
name = "td3"
overrides = ['run.representation="identity"']
"#;

fn local_slurm() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/slurm/local-slurm.sh")
}

/// Stops the local SLURM on drop, if this test started it.
struct Cluster {
    started_here: bool,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        if self.started_here {
            let _ = Command::new(local_slurm()).arg("stop").status();
        }
    }
}

fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn a_two_cell_grid_runs_as_a_slurm_array_and_the_report_reads_both_cells() {
    let started = Instant::now();
    let out = Command::new(local_slurm()).arg("start").output().expect("local-slurm.sh runs");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    if out.status.code() == Some(3) {
        println!("SKIPPED: SLURM cannot be installed here: {}", err.trim());
        return;
    }
    assert!(out.status.success(), "local-slurm.sh start failed ({}):\n{err}", out.status);
    let _cluster = Cluster { started_here: !err.contains("already running") };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let conf = stdout
        .lines()
        .find_map(|l| l.strip_prefix("export SLURM_CONF="))
        .unwrap_or_else(|| panic!("no SLURM_CONF in: {stdout}"))
        .to_string();
    eprintln!("SLURM up in {:.1} s ({err})", started.elapsed().as_secs_f64());

    let scratch = Scratch::new("grid-slurm");
    let dir = scratch.path();
    scratch.write("task.toml", TASK);
    scratch.write("grid.toml", GRID);
    let out = Command::new(bin("acr-grid"))
        .args(["emit-slurm", "grid.toml", "--runs-dir", "runs", "--cpus-per-task", "1", "--time", "00:10:00"])
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let script = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let text = std::fs::read_to_string(&script).unwrap();
    assert!(text.contains("#SBATCH --array=0-1"), "{text}");
    assert!(text.contains("'reacher-vertical/td3/seed-1'"), "{text}");

    let mut sbatch = Command::new("sbatch")
        .args(["--wait", &script])
        .env("SLURM_CONF", &conf)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sbatch starts");
    let deadline = Instant::now() + Duration::from_secs(300);
    let status = loop {
        if let Some(status) = sbatch.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = sbatch.kill();
            let _ = Command::new("scancel").arg("--name=acr-slurm").env("SLURM_CONF", &conf).status();
            panic!("the array did not finish within 300 s");
        }
        std::thread::sleep(Duration::from_millis(500));
    };
    let logs: String = std::fs::read_dir(dir.join("runs/slurm/slurm"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "out"))
        .map(|e| format!("--- {}\n{}", e.path().display(), std::fs::read_to_string(e.path()).unwrap_or_default()))
        .collect();
    assert!(status.success(), "sbatch --wait: {status}\n{logs}");

    // Both cells ran, each inside an array task of the job.
    for seed in [0, 1] {
        let cell = dir.join(format!("runs/slurm/reacher-vertical/td3/seed-{seed}"));
        let summary = read_json(&cell.join("summary.json"));
        assert_eq!(summary["stopped_early"], false, "{summary}");
        let record = read_json(&cell.join("cell.json"));
        let launch = &record["launches"][0];
        assert_eq!(launch["outcome"], "done", "{record}");
        assert!(launch["slurm_job"].as_str().is_some_and(|j| j.contains("array task")), "not run by SLURM: {record}\n{logs}");
        let prefix = protocol::names::file_prefix(&protocol::RunId::new(record["run_name"].as_str().unwrap()).unwrap());
        let root = protocol::names::ipc_root();
        let left: Vec<String> = ["/dev/shm".to_string(), root.clone(), format!("{root}services"), format!("{root}nodes")]
            .iter()
            .flat_map(|d| std::fs::read_dir(d).into_iter().flatten().flatten())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&prefix))
            .collect();
        assert!(left.is_empty(), "left behind: {left:?}");
    }

    let out = Command::new(bin("acr-grid")).args(["report", "grid.toml", "--runs-dir", "runs"]).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = read_json(&dir.join("runs/slurm/table.json"));
    let row = &table[0];
    assert_eq!(row["seeds"], 2, "{row}");
    assert!(row["final_mean"].is_f64() && row["auc_mean"].is_f64(), "{row}");
    eprintln!("SLURM test done in {:.1} s", started.elapsed().as_secs_f64());
}
