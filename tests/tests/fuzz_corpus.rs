//! The fuzz corpus as a regression suite (issue 19): every file under `fuzz/corpus/<target>/`
//! (inputs libFuzzer kept for their coverage, minimised) and `fuzz/regressions/<target>/`
//! (inputs that once crashed a target, kept after the fix) goes through the same check as the
//! fuzz target (`fuzz/checks.rs`): no panic, and what is accepted holds the target's property.
//! `deploy/fuzz.sh` runs the fuzzers themselves.

use std::path::Path;

#[path = "../../fuzz/checks.rs"]
mod checks;

fn replay(target: &str, check: fn(&[u8])) {
    let root = acr_tests::repo_root().join("fuzz");
    let mut seen = 0;
    for dir in ["corpus", "regressions"] {
        let dir = root.join(dir).join(target);
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_file() {
                let data = std::fs::read(&path).unwrap();
                let outcome = std::panic::catch_unwind(|| check(&data));
                assert!(outcome.is_ok(), "{} fails the {target} check", path.display());
                seen += 1;
            }
        }
    }
    assert!(seen > 0 || target == "replay", "no corpus for {target} under {}", Path::new("fuzz/corpus").display());
}

#[test]
fn chunk() {
    replay("chunk", checks::chunk);
}

#[test]
fn weights() {
    replay("weights", checks::weights);
}

#[test]
fn messages() {
    replay("messages", checks::messages);
}

#[test]
fn policy_file() {
    replay("policy_file", checks::policy_file);
}

#[test]
fn checkpoint() {
    replay("checkpoint", checks::checkpoint);
}

#[test]
fn replay_buffer() {
    replay("replay", checks::replay);
}

#[test]
fn config() {
    replay("config", checks::config);
}
