//! Dimensions: the cheap specs (`protocol::tasks`'s table) agree with the compiled models and the
//! observations, and the models carry the facts sheet's masses and geometry.

use actors::envs::{self, EnvError, TASK_NAMES};
use mujoco_rs::prelude::MjtObjBase;

#[test]
fn every_task_has_a_spec_of_the_papers_sizes() {
    let expected = [
        ("reacher-vertical", 11, 2, 100, 2),
        ("reacher-turn", 11, 2, 100, 2),
        ("reacher-push", 14, 2, 100, 2),
        ("pusher", 23, 7, 100, 5),
        ("striker", 23, 7, 100, 5),
        ("thrower", 23, 7, 100, 5),
        ("maze-medium", 4, 2, 600, 1),
        ("maze-large", 4, 2, 800, 1),
        ("maze-ultra", 4, 2, 1000, 1),
    ];
    assert_eq!(
        TASK_NAMES.to_vec(),
        expected.iter().map(|e| e.0).collect::<Vec<_>>()
    );
    for (name, obs_dim, act_dim, steps, frame_skip) in expected {
        let spec = envs::spec(name).unwrap();
        assert_eq!(spec.name, name);
        assert_eq!((spec.obs_dim, spec.act_dim), (obs_dim, act_dim), "{name}");
        assert_eq!(
            (spec.act_low.len(), spec.act_high.len()),
            (act_dim, act_dim),
            "{name}"
        );
        assert_eq!(spec.max_episode_steps, steps, "{name}");
        assert_eq!(spec.frame_skip, frame_skip, "{name}");
        assert_eq!(spec.timestep, 0.01, "{name}");
        assert!((spec.dt - 0.01 * frame_skip as f64).abs() < 1e-15, "{name}");
        assert!(
            spec.act_low.iter().zip(&spec.act_high).all(|(l, h)| l < h),
            "{name}"
        );
        // The spec serialises for the learner.
        let json = serde_json::to_string(&spec).unwrap();
        assert!(json.contains(&format!("\"name\":\"{name}\"")), "{json}");
    }
    let thrower = envs::spec("thrower").unwrap();
    assert_eq!(
        thrower.act_high,
        vec![10.0, 10.0, 10.0, 10.0, 15.0, 15.0, 15.0]
    );
    assert_eq!(envs::spec("striker").unwrap().act_high, vec![3.0; 7]);
    assert_eq!(envs::spec("pusher").unwrap().act_low, vec![-2.0; 7]);
}

#[test]
fn an_unknown_name_lists_the_known_ones() {
    for result in [
        envs::spec("thrown").map(|_| ()),
        envs::make("thrown").map(|_| ()),
    ] {
        let err = result.unwrap_err();
        assert!(matches!(err, EnvError::UnknownEnv { .. }));
        let msg = err.to_string();
        assert!(msg.contains("'thrown'"), "{msg}");
        for name in TASK_NAMES {
            assert!(msg.contains(name), "{msg} does not list {name}");
        }
    }
}

#[test]
fn specs_match_the_compiled_models_and_the_observations() {
    for name in TASK_NAMES {
        let spec = envs::spec(name).unwrap();
        let model = envs::compile_model(name).unwrap();
        let m = model.ffi();
        assert_eq!(m.nu as usize, spec.act_dim, "{name}: actuators");
        assert_eq!(m.opt.timestep, spec.timestep, "{name}: timestep");
        for (i, range) in model.actuator_ctrlrange().iter().enumerate() {
            assert_eq!(
                [range[0] as f32, range[1] as f32],
                [spec.act_low[i], spec.act_high[i]],
                "{name}"
            );
        }
        let mut env = envs::make(name).unwrap();
        assert_eq!(env.spec(), &spec);
        assert_eq!(env.reset(Some(1)).len(), spec.obs_dim, "{name}: reset obs");
        let step = env.step(&vec![0.0; spec.act_dim]).unwrap();
        assert_eq!(step.obs.len(), spec.obs_dim, "{name}: step obs");
        assert!(
            step.obs.iter().all(|x| x.is_finite()),
            "{name}: {:?}",
            step.obs
        );
    }
}

#[test]
fn state_sizes_and_integrators_are_the_originals() {
    // (name, nq, nv, integrator: 0 Euler, 1 RK4, gravity z); gears 200 (reachers), 1 (arms), 100 (mazes)
    let expected = [
        ("reacher-vertical", 2, 2, 1, -9.81),
        ("reacher-turn", 3, 3, 1, -9.81),
        ("reacher-push", 5, 5, 1, -9.81),
        ("pusher", 11, 11, 0, 0.0),
        ("striker", 16, 15, 0, 0.0),
        ("thrower", 16, 15, 0, -9.81),
        ("maze-medium", 2, 2, 0, 0.0),
        ("maze-large", 2, 2, 0, 0.0),
        ("maze-ultra", 2, 2, 0, 0.0),
    ];
    for (name, nq, nv, integrator, gravity) in expected {
        let model = envs::compile_model(name).unwrap();
        let m = model.ffi();
        assert_eq!((m.nq as usize, m.nv as usize), (nq, nv), "{name}");
        assert_eq!(m.opt.integrator as i32, integrator, "{name}");
        assert_eq!(m.opt.gravity[2], gravity, "{name}");
        let gear = if name.starts_with("reacher") {
            200.0
        } else if name.starts_with("maze") {
            100.0
        } else {
            1.0
        };
        assert!(
            model.actuator_gear().iter().all(|g| g[0] == gear),
            "{name}: gear {gear}"
        );
    }
}

fn body_mass(name: &str, body: &str) -> f64 {
    let model = envs::compile_model(name).unwrap();
    let id = model
        .name_to_id(MjtObjBase::mjOBJ_BODY, body)
        .unwrap_or_else(|| panic!("{name}: no body {body}"));
    model.body_mass()[id]
}

#[test]
fn masses_are_the_facts_sheets_verified_values() {
    let expected = [
        ("reacher-vertical", "body0", 0.284838),
        ("reacher-vertical", "body1", 0.284838),
        ("reacher-vertical", "fingertip", 0.0335103),
        ("reacher-turn", "spinner", 2.45882),
        ("reacher-push", "box0", 0.512),
        ("pusher", "r_shoulder_pan_link", 7.29352),
        // The capsule of radius .1 and length .2 at density 300 weighs π; the sheet prints 3.14159.
        #[allow(clippy::approx_constant)]
        ("pusher", "r_shoulder_lift_link", 3.14159),
        ("pusher", "r_upper_arm_roll_link", 0.0854513),
        ("pusher", "r_upper_arm_link", 1.6286),
        ("pusher", "r_elbow_flex_link", 0.40715),
        ("pusher", "r_forearm_roll_link", 0.0854513),
        ("pusher", "r_forearm_link", 0.842732),
        ("pusher", "r_wrist_flex_link", 0.00502655),
        ("pusher", "r_wrist_roll_link", 0.180956),
        ("pusher", "tips_arm", 0.00251327),
        ("pusher", "object", 1.309e-8),
        ("striker", "r_wrist_roll_link", 0.0854513),
        ("striker", "tips_arm", 0.0432),
        ("striker", "object", 0.15708),
        ("striker", "coaster", 40.2124),
        ("thrower", "goal", 0.0722),
        ("thrower", "ball", 0.00282743),
        ("maze-medium", "particle", 4.18879),
    ];
    for (name, body, mass) in expected {
        let found = body_mass(name, body);
        // Within half a unit of the sheet's last printed digit (all values carry ≥ 3 digits).
        let printed = format!("{mass:e}");
        let digits = printed.split('e').next().unwrap().replace('.', "").len() as i32;
        let exponent: i32 = printed.split('e').nth(1).unwrap().parse().unwrap();
        let half_unit = 0.5 * 10f64.powi(exponent - digits + 1);
        assert!(
            (found - mass).abs() <= half_unit,
            "{name} {body}: mass {found}, expected {mass} ± {half_unit}"
        );
    }
}

#[test]
fn arm_tips_sit_where_the_facts_sheet_puts_them() {
    // The default-pose positions the facts sheet verified on the original models.
    let mut pusher = envs::arm::ArmEnv::new(envs::arm::ArmKind::Pusher).unwrap();
    pusher.set_state(&[0.0; 11], &[0.0; 11]).unwrap();
    let tips = pusher.sim().data().xpos()[pusher
        .sim()
        .model()
        .name_to_id(MjtObjBase::mjOBJ_BODY, "tips_arm")
        .unwrap()];
    assert!(
        tips.iter()
            .zip([0.821, -0.6, 0.0])
            .all(|(a, b)| (a - b).abs() < 1e-9),
        "{tips:?}"
    );
    let mut thrower = envs::arm::ArmEnv::new(envs::arm::ArmKind::Thrower).unwrap();
    let mut q = thrower.sim().model_qpos0().to_vec();
    q[..7].fill(0.0);
    thrower.set_state(&q, &[0.0; 15]).unwrap();
    let id = thrower
        .sim()
        .model()
        .name_to_id(MjtObjBase::mjOBJ_BODY, "r_wrist_roll_link")
        .unwrap();
    let wrist = thrower.sim().data().xpos()[id];
    assert!(
        wrist
            .iter()
            .zip([0.5, -0.7226, 0.2967])
            .all(|(a, b)| (a - b).abs() < 1e-4),
        "{wrist:?}"
    );
}

#[test]
fn maze_layouts_have_the_documented_cells() {
    use envs::maze::MazeKind;
    for (kind, rows, cols, goal, empty) in [
        (MazeKind::Medium, 8, 8, (6, 6), 25),
        (MazeKind::Large, 9, 12, (7, 9), 45),
        (MazeKind::Ultra, 12, 16, (10, 14), 88),
    ] {
        let layout = kind.layout().unwrap();
        assert_eq!((layout.rows, layout.cols), (rows, cols), "{kind:?}");
        assert_eq!(layout.goal, goal, "{kind:?}");
        assert_eq!(layout.reset_cells.len(), empty + 1, "{kind:?}");
        assert_eq!(*layout.reset_cells.last().unwrap(), goal, "{kind:?}");
        assert_eq!(layout.walls.len() + empty + 1, rows * cols, "{kind:?}");
        // One wall geom per '#', plus the ground and the particle.
        let model = envs::compile_model(kind.name()).unwrap();
        assert_eq!(
            model.ffi().ngeom as usize,
            layout.walls.len() + 2,
            "{kind:?}"
        );
    }
}

#[test]
fn malformed_maze_layouts_are_rejected_with_the_cause() {
    use envs::maze::MazeLayout;
    let err = MazeLayout::parse("maze-test", "###\\#O\\###")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("maze-test") && err.contains("row 1") && err.contains("expected 3"),
        "{err}"
    );
    let err = MazeLayout::parse("maze-test", "###\\#X#\\###")
        .unwrap_err()
        .to_string();
    assert!(err.contains("'X'"), "{err}");
    let err = MazeLayout::parse("maze-test", "###\\#O#\\###")
        .unwrap_err()
        .to_string();
    assert!(err.contains("0 goal cells"), "{err}");
}
