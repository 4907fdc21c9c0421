//! Shared helpers for the end-to-end tests in `tests/tests/`: where the real binaries are, and
//! scratch folders that clean up after themselves.
//!
//! The tests start the real `learner` and `actor` binaries. `deploy/test.sh` builds them first
//! (`cargo build --workspace --bins`); they sit in the same target folder as the test binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Path of a workspace binary (`learner`, `actor`) built in the same profile as this test.
/// `ACR_BIN_DIR` overrides the folder.
pub fn bin(name: &str) -> PathBuf {
    let dir = match std::env::var_os("ACR_BIN_DIR") {
        Some(dir) => PathBuf::from(dir),
        None => {
            // target/<profile>/deps/<test-binary> -> target/<profile>/
            let exe = std::env::current_exe().expect("the test binary knows its path");
            exe.parent().and_then(Path::parent).expect("test binary lives in target/<profile>/deps").to_path_buf()
        }
    };
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: build the binaries first with `cargo build --workspace --bins` (deploy/test.sh does)",
        path.display()
    );
    path
}

/// Runs a binary to completion with the given arguments, in `cwd`.
pub fn run_in(cwd: &Path, name: &str, args: &[&str]) -> Output {
    Command::new(bin(name)).args(args).current_dir(cwd).output().expect("the binary starts")
}

/// A scratch folder under the system temp dir, removed on drop.
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("acr-test-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir is writable");
        Self(dir)
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
    /// Writes `text` to `name` inside the folder and returns its path.
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, text).expect("temp file is writable");
        path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Standard error of a finished process, as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Standard output of a finished process, as text.
pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The `[schedule]`, `[acr]`, `[policy]` and `[replay]` sections of a tiny run that trains in seconds (200
/// random chunks, 20 pre-training steps, 32-unit networks; no evaluation until the end), for
/// tests that need a real run rather than a good policy. Append `[run]` and `[actors]`.
pub const TINY_TRAINING: &str = r#"
[schedule]
random_chunks = 200
publish_interval = 20
eval_interval = 100000
eval_episodes = 1
max_lead_steps = 200
metrics_interval_s = 0.3

[acr]
pretrain_encoder_steps = 20
pretrain_decoder_steps = 20
range_batch_size = 200
d_model = 16
d_ff = 32
model_hidden = 32
decoder_hidden = 32
update_interval = 200

[policy]
hidden = 32

[replay]
batch_size = 32
buffer_size = 10000
"#;

/// [`TINY_TRAINING`] with some of its values changed: each override is `("section.key",
/// "value")` (the value as TOML writes it). A key the section has is replaced in place; a new
/// one is added at the end of its section (the learner refuses unknown keys, so a typo fails
/// the run by name). A section TINY_TRAINING does not have panics.
pub fn tiny_training(overrides: &[(&str, &str)]) -> String {
    let mut sections: Vec<(String, Vec<String>)> = Vec::new();
    for line in TINY_TRAINING.lines().filter(|l| !l.trim().is_empty()) {
        match line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            Some(name) => sections.push((name.to_string(), Vec::new())),
            None => sections.last_mut().expect("TINY_TRAINING starts with a section").1.push(line.to_string()),
        }
    }
    for (path, value) in overrides {
        let (section, key) = path.split_once('.').unwrap_or_else(|| panic!("override {path}: expected section.key"));
        let lines = &mut sections
            .iter_mut()
            .find(|(name, _)| name == section)
            .unwrap_or_else(|| panic!("override {path}: TINY_TRAINING has no [{section}]"))
            .1;
        let line = format!("{key} = {value}");
        match lines.iter_mut().find(|l| l.split('=').next().is_some_and(|k| k.trim() == key)) {
            Some(existing) => *existing = line,
            None => lines.push(line),
        }
    }
    sections.iter().map(|(name, lines)| format!("\n[{name}]\n{}\n", lines.join("\n"))).collect()
}

/// A run id that no other test (or run) on this machine uses.
pub fn unique_name(tag: &str) -> String {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
    format!("{tag}-{}-{}", std::process::id(), nanos % 1_000_000)
}

/// The iceoryx2 files of run `run` still present (its per-run prefix `acr<uid>_<run>_`).
pub fn shm_files_of(run: &str) -> Vec<String> {
    shm_files_with(&protocol::names::file_prefix_of(protocol::names::uid(), &protocol::RunId::new(run).unwrap(), None))
}

/// The iceoryx2 files of run `run` in host namespace `ns` (`ACR_IOX_NAMESPACE`) still present.
pub fn shm_files_in(run: &str, ns: &str) -> Vec<String> {
    shm_files_with(&protocol::names::file_prefix_of(protocol::names::uid(), &protocol::RunId::new(run).unwrap(), Some(ns)))
}

fn shm_files_with(prefix: &str) -> Vec<String> {
    let mut left = Vec::new();
    for dir in protocol::names::ipc_dirs() {
        let dir = dir.trim_end_matches('/');
        if let Ok(entries) = std::fs::read_dir(dir) {
            for entry in entries.flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                if name.contains(prefix) {
                    left.push(format!("{dir}/{name}"));
                }
            }
        }
    }
    left
}

/// The root of this checkout.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is inside the checkout").to_path_buf()
}

/// The interpreter of the tests' shared Python environment (`deploy/python-env.sh`: numpy,
/// safetensors, tensorboard, iceoryx2, gymnasium with MuJoCo), or `None` (after saying why)
/// where it cannot be made and `ACR_REQUIRE_PYTHON=1` is not set.
pub fn python() -> Option<PathBuf> {
    let out = Command::new("bash").arg(repo_root().join("deploy/python-env.sh")).output().expect("bash runs");
    if out.status.success() {
        let venv = String::from_utf8_lossy(&out.stdout).trim().to_string();
        return Some(PathBuf::from(venv).join("bin/python"));
    }
    let why = format!("deploy/python-env.sh failed:\n{}", stderr(&out));
    if std::env::var("ACR_REQUIRE_PYTHON").is_ok_and(|v| v == "1") {
        panic!("{why}");
    }
    eprintln!("SKIPPED the Python half of this test (set ACR_REQUIRE_PYTHON=1 to fail instead): {why}");
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_training_replaces_adds_and_keeps_the_rest() {
        let text = tiny_training(&[("acr.decoder_hidden", "48"), ("schedule.replay_ratio", "1.0")]);
        let acr = text.split("[acr]").nth(1).unwrap().split('[').next().unwrap();
        assert!(acr.contains("decoder_hidden = 48") && !acr.contains("decoder_hidden = 32"), "{acr}");
        let schedule = text.split("[schedule]").nth(1).unwrap().split('[').next().unwrap();
        assert!(schedule.contains("replay_ratio = 1.0") && schedule.contains("random_chunks = 200"), "{schedule}");
        assert_eq!(tiny_training(&[]).lines().filter(|l| l.contains('=')).count(), TINY_TRAINING.lines().filter(|l| l.contains('=')).count());
    }

    #[test]
    #[should_panic(expected = "TINY_TRAINING has no [ppo]")]
    fn tiny_training_refuses_a_section_it_lacks() {
        tiny_training(&[("ppo.clip", "0.2")]);
    }
}
