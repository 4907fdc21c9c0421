//! The two binaries' command lines: help text, and exit status 2 with a message that names the
//! problem for bad arguments and bad configs.

use acr_tests::{run_in, stderr, stdout, Scratch};

const GOOD: &str = r#"
[run]
name = "cli-test"
env = "pusher"
seed = 3
total_env_steps = 20000

[actors]
processes = 2
envs_per_actor = 1
"#;

#[test]
fn learner_help_explains_every_option() {
    let dir = Scratch::new("learner-help");
    let out = run_in(dir.path(), "learner", &["--help"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let help = stdout(&out);
    for option in ["--config", "--run-dir", "--set", "--check", "RUST_LOG"] {
        assert!(help.contains(option), "learner --help does not mention {option}:\n{help}");
    }
}

#[test]
fn actor_help_explains_every_option() {
    let dir = Scratch::new("actor-help");
    let out = run_in(dir.path(), "actor", &["--help"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let help = stdout(&out);
    for option in ["--env", "--num-envs", "--run-id", "--actor-id", "--seed", "--rollout", "--episodes"] {
        assert!(help.contains(option), "actor --help does not mention {option}:\n{help}");
    }
}

#[test]
fn learner_missing_config_exits_2_naming_the_file() {
    let dir = Scratch::new("missing");
    let out = run_in(dir.path(), "learner", &["--config", "missing.toml"]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("missing.toml"), "{err}");
    assert_eq!(err.trim_end().lines().filter(|l| l.starts_with("error:")).count(), 1, "{err}");
}

#[test]
fn learner_unknown_field_exits_2_naming_the_field() {
    let dir = Scratch::new("unknown");
    let path = dir.write("bad.toml", &GOOD.replace("seed = 3", "seed = 3\nsede = 4"));
    let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("sede") && err.contains("bad.toml"), "{err}");
}

#[test]
fn learner_out_of_range_field_exits_2_naming_field_and_range() {
    let dir = Scratch::new("range");
    let path = dir.write("bad.toml", &GOOD.replace("processes = 2", "processes = 500"));
    let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("actors.processes") && err.contains("0..=64") && err.contains("500"), "{err}");
}

#[test]
fn learner_wrong_type_exits_2_naming_the_field() {
    let dir = Scratch::new("type");
    let path = dir.write("bad.toml", &GOOD.replace("seed = 3", "seed = \"three\""));
    let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("run.seed"), "{err}");
}

#[test]
fn learner_unknown_task_lists_the_known_ones() {
    let dir = Scratch::new("task");
    let path = dir.write("bad.toml", &GOOD.replace("\"pusher\"", "\"pushr\""));
    let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("run.env") && err.contains("maze-ultra") && err.contains("pushr"), "{err}");
}

#[test]
fn learner_check_prints_resolved_config_with_overrides() {
    let dir = Scratch::new("check");
    let path = dir.write("good.toml", GOOD);
    let out = run_in(
        dir.path(),
        "learner",
        &["--config", path.to_str().unwrap(), "--check", "--set", "schedule.replay_ratio=0.5", "--set", "run.seed=9"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let resolved = stdout(&out);
    assert!(resolved.contains("replay_ratio = 0.5"), "{resolved}");
    assert!(resolved.contains("seed = 9"), "{resolved}");
    // Defaults are written out in full, and so is the schedule derived from the budget
    // (schedule.from_budget: 20000 steps give min(T/3, 40000) = 6666 random steps as chunks of 4).
    assert!(resolved.contains("publish_interval = 50"), "{resolved}");
    assert!(resolved.contains("from_budget = true") && resolved.contains("random_chunks = 1666"), "{resolved}");
}

#[test]
fn learner_check_refuses_replay_buffers_beyond_memory() {
    let dir = Scratch::new("check-memory");
    let path = dir.write("good.toml", GOOD);
    let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap(), "--check"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("replay buffers: D_r"), "{}", stderr(&out));
    // The largest buffer_size the config accepts: about 360 GiB of replay on Pusher.
    let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
    let available_kib: u64 = meminfo
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .unwrap_or(0);
    if available_kib == 0 || available_kib > 300 << 20 {
        eprintln!("skipped: MemAvailable unknown or above 300 GiB");
        return;
    }
    let out = run_in(
        dir.path(),
        "learner",
        &["--config", path.to_str().unwrap(), "--check", "--set", "replay.buffer_size=2147483648"],
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(err.contains("replay.buffer_size = 2147483648") && err.contains("available"), "{err}");
}

/// Issue 34 moved `td3.hidden` to `[policy]`, `td3.batch_size` and `td3.buffer_size` to
/// `[replay]`: the old names are refused naming the new place, in a file, by `--set`, and in a
/// run folder's config.toml written before the move (a committed grid cell); the new ones read.
#[test]
fn the_moved_fields_are_refused_by_their_old_names_naming_the_new_place() {
    let dir = Scratch::new("check-moved");
    let only_error = |out: &std::process::Output| {
        assert_eq!(out.status.code(), Some(2), "{}", stderr(out));
        stderr(out)
    };
    let old = dir.write("old.toml", &format!("{GOOD}\n[td3]\nbatch_size = 100\n"));
    let err = only_error(&run_in(dir.path(), "learner", &["--config", old.to_str().unwrap(), "--check"]));
    assert!(err.contains("old.toml") && err.contains("`td3.batch_size` moved to `replay.batch_size` (issue 34)"), "{err}");
    let good = dir.write("good.toml", GOOD);
    let err = only_error(&run_in(dir.path(), "learner", &["--config", good.to_str().unwrap(), "--set", "td3.hidden=64", "--check"]));
    assert!(err.contains("override `td3.hidden=64`") && err.contains("moved to `policy.hidden`") && !err.contains("good.toml"), "{err}");
    let committed = acr_tests::repo_root().join("deploy/results/issue33/issue33-parity/cells/maze-medium/td3/seed-101/config.toml");
    let err = only_error(&run_in(dir.path(), "learner", &["--config", committed.to_str().unwrap(), "--check"]));
    assert!(err.contains("`td3.hidden` moved to `policy.hidden` (issue 34)"), "{err}");
    // The new places read, and the resolved config writes them out.
    let out = run_in(
        dir.path(),
        "learner",
        &["--config", good.to_str().unwrap(), "--set", "policy.hidden=64", "--set", "replay.buffer_size=5000", "--check"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let resolved = stdout(&out);
    assert!(resolved.contains("[policy]\nhidden = 64\n"), "{resolved}");
    assert!(resolved.contains("[replay]\nbatch_size = 100\nbuffer_size = 5000\n"), "{resolved}");
}

#[test]
fn a_second_learner_on_a_live_run_folder_is_refused_and_changes_nothing() {
    let dir = Scratch::new("run-lock");
    let path = dir.write("good.toml", GOOD);
    let run_dir = dir.path().join("run");
    std::fs::create_dir_all(&run_dir).unwrap();
    // This process holds the run folder's lock, as a live learner does.
    let held = learner::files::ExclusiveLock::try_acquire(&run_dir.join("learner.lock")).unwrap().unwrap();
    let pid = std::process::id().to_string();
    let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("in use by another learner") && stderr(&out).contains(&pid), "{}", stderr(&out));
    assert!(!run_dir.join("config.toml").exists() && !run_dir.join("metrics.jsonl").exists());
    // A resume of the live run is refused before it reads or writes anything either.
    let live_config = format!("# the live run's\n{GOOD}");
    std::fs::write(run_dir.join("config.toml"), &live_config).unwrap();
    let out = run_in(dir.path(), "learner", &["--resume", run_dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("in use by another learner"), "{}", stderr(&out));
    assert_eq!(std::fs::read_to_string(run_dir.join("config.toml")).unwrap(), live_config);
    drop(held);
}

#[test]
fn learner_bad_override_exits_2() {
    let dir = Scratch::new("override");
    let path = dir.write("good.toml", GOOD);
    let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap(), "--set", "noequals"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("noequals"), "{}", stderr(&out));
}

#[test]
fn actor_unknown_env_exits_2_listing_the_known_ones() {
    let dir = Scratch::new("actor-env");
    let out = run_in(dir.path(), "actor", &["--env", "thrown", "--rollout", "zero", "--episodes", "1"]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("thrown") && err.contains("thrower"), "{err}");
}

#[test]
fn every_config_field_is_documented_in_the_configs_readme() {
    let dir = Scratch::new("doc");
    let path = dir.write("good.toml", GOOD);
    let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap(), "--check"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let readme_path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/configs/README.md");
    let readme = std::fs::read_to_string(readme_path).expect("deploy/configs/README.md exists");
    let mut section = String::new();
    let mut checked = 0;
    for line in stdout(&out).lines() {
        let line = line.trim();
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name.to_string();
        } else if let Some((key, _)) = line.split_once(" = ") {
            let field = format!("`{section}.{key}`");
            assert!(readme.contains(&field), "{field} is not documented in deploy/configs/README.md (run deploy/gen-config-doc.py)");
            checked += 1;
        }
    }
    assert!(checked > 40, "only {checked} fields seen");
}

#[test]
fn every_task_config_in_deploy_is_valid() {
    let dir = Scratch::new("deploy-configs");
    let configs = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/configs");
    let mut seen = 0;
    for entry in std::fs::read_dir(configs).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap(), "--check"]);
            assert!(out.status.success(), "{}: {}", path.display(), stderr(&out));
            seen += 1;
        }
    }
    assert!(seen >= 10, "expected the nine task configs and the quickstart, found {seen}");
}

#[test]
fn learner_refuses_a_run_folder_that_holds_a_run() {
    let dir = Scratch::new("occupied");
    let path = dir.write("good.toml", GOOD);
    let run_dir = dir.path().join("old-run");
    std::fs::create_dir_all(&run_dir).unwrap();
    std::fs::write(run_dir.join("metrics.jsonl"), "{\"env_steps\":1}\n").unwrap();
    let out = run_in(dir.path(), "learner", &["--config", path.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("already holds a run"), "{}", stderr(&out));
    // Nothing already stored was touched.
    assert_eq!(std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap(), "{\"env_steps\":1}\n");
}

/// A checkout moved whole keeps working: the actor's RUNPATH names MuJoCo relative to the
/// binary first (`$ORIGIN/../../.mujoco/lib`), so a copy of `target/<profile>/actor` beside a
/// copy of `.mujoco/lib` loads that copy's library (the dynamic loader's own trace says which).
/// Only where the build's target folder is the checkout's own `target/` (the README's test
/// command; not where `CARGO_TARGET_DIR` puts it elsewhere, as `.ci/run` does).
#[test]
fn a_moved_checkout_finds_its_own_mujoco() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().canonicalize().unwrap();
    let actor = acr_tests::bin("actor").canonicalize().unwrap();
    let profile_dir = actor.parent().unwrap();
    if profile_dir.parent() != Some(repo.join("target").as_path()) {
        eprintln!("SKIPPED: the binaries are in {}, not in this checkout's target/", profile_dir.display());
        return;
    }
    let moved = Scratch::new("moved-checkout");
    let profile = profile_dir.file_name().unwrap();
    let bin_dir = moved.path().join("target").join(profile);
    let lib_dir = moved.path().join(".mujoco/lib");
    std::fs::create_dir_all(&bin_dir).unwrap();
    std::fs::create_dir_all(&lib_dir).unwrap();
    std::fs::copy(&actor, bin_dir.join("actor")).unwrap();
    std::fs::copy(repo.join(".mujoco/lib/libmujoco.so.3.17.0"), lib_dir.join("libmujoco.so.3.17.0")).unwrap();
    let out = std::process::Command::new(bin_dir.join("actor"))
        .args(["--env", "reacher-vertical", "--rollout", "zero", "--episodes", "1"])
        .env("LD_DEBUG", "libs")
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let trace = stderr(&out);
    // `calling init: <moved>/target/<profile>/../../.mujoco/lib/libmujoco.so.3.17.0`
    let root = moved.path().display().to_string();
    let loaded: Vec<&str> = trace.lines().filter(|l| l.contains("calling init:") && l.contains("libmujoco")).collect();
    assert!(
        loaded.len() == 1 && loaded[0].contains(&format!("init: {root}/")),
        "the moved actor did not load its own MuJoCo (under {root}): {loaded:?}"
    );
}

/// `ACR_MUJOCO_LIB`: the set-up takes an existing MuJoCo 3.17.0 instead of the wheel (run here
/// on a copy of the script, whose checkout is a scratch folder), and refuses a missing or
/// foreign library saying so.
#[test]
fn setup_takes_an_existing_mujoco_and_refuses_a_foreign_one() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf();
    let scratch = Scratch::new("setup-existing");
    std::fs::create_dir_all(scratch.path().join("deploy")).unwrap();
    let script = scratch.path().join("deploy/setup.sh");
    std::fs::copy(repo.join("deploy/setup.sh"), &script).unwrap();
    let setup = |lib: &std::path::Path| {
        std::process::Command::new("bash").arg(&script).env("ACR_MUJOCO_LIB", lib).output().unwrap()
    };
    let ours = repo.join(".mujoco/lib");
    let out = setup(&ours);
    assert!(out.status.success(), "{}", stderr(&out));
    let installed = scratch.path().join(".mujoco/lib/libmujoco.so.3.17.0");
    assert_eq!(std::fs::read(&installed).unwrap(), std::fs::read(ours.join("libmujoco.so.3.17.0")).unwrap());
    assert_eq!(std::fs::read_link(scratch.path().join(".mujoco/lib/libmujoco.so")).unwrap(), std::path::Path::new("libmujoco.so.3.17.0"));
    // Again: nothing to do.
    assert!(setup(&ours).status.success());

    let out = setup(&scratch.path().join("nowhere"));
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("there is no libmujoco.so.3.17.0 there"), "{}", stderr(&out));
    let fake = scratch.path().join("fake");
    std::fs::create_dir_all(&fake).unwrap();
    std::fs::write(fake.join("libmujoco.so.3.17.0"), b"not a library").unwrap();
    let out = setup(&fake);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("is not a loadable MuJoCo library"), "{}", stderr(&out));
    // The earlier install is untouched by the refusals.
    assert_eq!(std::fs::read(&installed).unwrap(), std::fs::read(ours.join("libmujoco.so.3.17.0")).unwrap());
}

/// Logs respect where they go (issue 35): no colour codes when stderr is a file or a pipe, for
/// every binary that logs; on a terminal (a pseudo-terminal from `script`, Debian's bsdutils)
/// colour, unless `NO_COLOR` is set.
#[test]
fn logs_carry_colour_only_on_a_terminal_and_never_with_no_color() {
    const ESC: &str = "\u{1b}[";
    let dir = Scratch::new("colour");
    // Redirected: the actor's rollout and the bridge's failed connection (the learner's log
    // is checked by every run of tests/tests/training.rs).
    let out = run_in(dir.path(), "actor", &["--env", "pusher", "--rollout", "random", "--episodes", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let log = stderr(&out);
    assert!(log.contains("INFO") && !log.contains(ESC), "{log:?}");
    let out = run_in(dir.path(), "bridge", &["actor-host", "--run-id", "colour", "--host", "h", "--connect", "tcp/127.0.0.1:1", "--timeout-s", "1"]);
    let log = stderr(&out);
    assert!(!log.is_empty() && !log.contains(ESC), "{log:?}");

    if std::process::Command::new("script").arg("--version").output().is_err() {
        eprintln!("skipped the terminal half: no `script` here");
        return;
    }
    let actor = acr_tests::bin("actor");
    let command = format!("{} --env pusher --rollout random --episodes 1", actor.display());
    let on_terminal = |no_color: Option<&str>| {
        let mut c = std::process::Command::new("script");
        c.args(["-qec", &command, "/dev/null"]).current_dir(dir.path()).env_remove("NO_COLOR");
        if let Some(v) = no_color {
            c.env("NO_COLOR", v);
        }
        let out = c.output().expect("script runs");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    assert!(on_terminal(None).contains(ESC), "no colour on a terminal");
    let plain = on_terminal(Some("1"));
    assert!(plain.contains("INFO") && !plain.contains(ESC), "NO_COLOR=1 still coloured: {plain:?}");
}

/// Issue 35's errors that pointed the wrong way, each now naming its cause: folders that are no
/// run for `eval`, `export` and `--resume`, a bad `--set` blamed on that `--set`, TOML's message
/// with its caret; and a refused `--resume` leaves nothing in the folder.
#[test]
fn learner_errors_name_their_cause_and_a_refused_resume_leaves_nothing() {
    let dir = Scratch::new("causes");
    std::fs::create_dir_all(dir.path().join("notarun")).unwrap();
    let only_error = |out: &std::process::Output| {
        assert_eq!(out.status.code(), Some(2), "{}", stderr(out));
        stderr(out)
    };
    for args in [&["eval", "notarun"][..], &["export", "notarun", "-o", "p.safetensors"]] {
        let err = only_error(&run_in(dir.path(), "learner", args));
        assert!(err.contains("notarun is not a run folder"), "{args:?}: {err}");
        assert!(!err.contains("interval_env_steps"), "{args:?} names a field that does not exist: {err}");
    }
    let err = only_error(&run_in(dir.path(), "learner", &["--resume", "nowhere"]));
    assert!(err.contains("--resume nowhere: no such folder") && !err.contains("bad config"), "{err}");
    let err = only_error(&run_in(dir.path(), "learner", &["--resume", "notarun"]));
    assert!(err.contains("--resume notarun: not a run folder") && !err.contains("bad config"), "{err}");
    let config = dir.write("good.toml", GOOD);
    let err = only_error(&run_in(dir.path(), "learner", &["--resume", "notarun", "--config", config.to_str().unwrap()]));
    assert!(err.contains("nothing to resume in notarun") && err.contains("metrics.jsonl"), "{err}");
    let left: Vec<_> = std::fs::read_dir(dir.path().join("notarun")).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.is_empty(), "a refused --resume left {left:?} behind");

    let err = only_error(&run_in(dir.path(), "learner", &["--config", config.to_str().unwrap(), "--set", "policy.hiden=3", "--check"]));
    assert!(err.contains("override `policy.hiden=3`") && err.contains("hiden") && !err.contains("good.toml"), "{err}");
    let bad = dir.write("syntax.toml", &GOOD.replace("seed = 3", "seed = = 3"));
    let err = only_error(&run_in(dir.path(), "learner", &["--config", bad.to_str().unwrap(), "--check"]));
    assert!(err.contains("syntax.toml") && err.contains("line 5") && err.contains("seed = = 3"), "{err}");
    assert!(err.lines().any(|l| l.trim_start().starts_with('|') && l.contains('^')), "the caret on its own line: {err}");
}
