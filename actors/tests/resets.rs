//! Reset distributions stay inside their bounds, and the reachers' contact rejection works.

use std::f64::consts::PI;

use actors::envs::Env;
use actors::envs::arm::{ArmEnv, ArmKind};
use actors::envs::maze::{MazeEnv, MazeKind};
use actors::envs::reacher::{MAX_RESET_TRIES, ReacherEnv, ReacherKind};

const RESETS: u64 = 300;

fn within(x: f64, low: f64, high: f64) -> bool {
    (low..=high).contains(&x)
}

/// Resets `env` RESETS times from one seed and hands each state to `check`.
fn for_each_reset<E: Env>(env: &mut E, mut check: impl FnMut(&E, &[f32])) {
    for i in 0..RESETS {
        let obs = env.reset(if i == 0 { Some(11) } else { None }).to_vec();
        check(env, &obs);
    }
}

#[test]
fn reacher_vertical_resets_are_contact_free_and_in_bounds() {
    let mut env = ReacherEnv::new(ReacherKind::Vertical).unwrap();
    let mut rejected = 0;
    for_each_reset(&mut env, |env, obs| {
        let (qpos, qvel) = (env.sim().qpos(), env.sim().qvel());
        assert!(qpos.iter().all(|&q| within(q, -PI, PI)), "{qpos:?}");
        assert!(qvel.iter().all(|&v| within(v, -0.005, 0.005)), "{qvel:?}");
        let target = env.task().target(env.sim());
        assert!(within(target[0], -0.2, 0.2) && target[1] == 0.0 && within(target[2], 0.05, 0.45));
        assert!(env.task().last_reset_contact_free() && env.sim().ncon() == 0);
        rejected += env.task().last_reset_tries() - 1;
        // The observation is the f32 image of the state.
        assert_eq!(obs[0], qpos[0].cos() as f32);
        assert_eq!(obs[4], target[0] as f32);
        assert_eq!(obs[6], qvel[0] as f32);
    });
    // The arm reaches the floor in about one draw in six (mean tries ≈ 1.2, facts sheet).
    let mean_tries = 1.0 + rejected as f64 / RESETS as f64;
    eprintln!("reacher-vertical: mean reset tries {mean_tries:.3} over {RESETS} resets");
    assert!(within(mean_tries, 1.05, 1.4), "mean tries {mean_tries}");
}

#[test]
fn reacher_turn_targets_lie_on_the_spinner_circle() {
    let mut env = ReacherEnv::new(ReacherKind::Turn).unwrap();
    for_each_reset(&mut env, |env, _| {
        let target = env.task().target(env.sim());
        let radius = ((target[0] - 0.35).powi(2) + (target[2] - 0.25).powi(2)).sqrt();
        assert!((radius - 0.15).abs() < 1e-12, "{target:?}");
        let (qpos, qvel) = (env.sim().qpos(), env.sim().qvel());
        assert!(qpos.iter().all(|&q| within(q, -PI, PI)), "{qpos:?}");
        assert!(within(qvel[0], -0.005, 0.005) && within(qvel[1], -0.005, 0.005));
        assert_eq!(qvel[2], 0.0);
        assert!(env.task().last_reset_contact_free() && env.sim().ncon() == 0);
    });
}

#[test]
fn reacher_push_rejects_boxes_in_the_floor() {
    let mut env = ReacherEnv::new(ReacherKind::Push).unwrap();
    let mut tries = Vec::new();
    let mut max_tilt: f64 = 0.0;
    for_each_reset(&mut env, |env, _| {
        let (qpos, qvel) = (env.sim().qpos(), env.sim().qvel());
        let (box_x, box_z, angle) = (qpos[2], qpos[3], qpos[4]);
        assert!(within(box_x, -0.2, 0.2) && within(box_z, 0.03, 0.05) && within(angle, -PI, PI));
        // Accepted boxes clear the floor: z > 0.04 (|cos θ| + |sin θ|).
        assert!(
            box_z > 0.04 * (angle.cos().abs() + angle.sin().abs()),
            "z {box_z} angle {angle}"
        );
        let tilt = (angle.rem_euclid(PI / 2.0)).min(PI / 2.0 - angle.rem_euclid(PI / 2.0));
        max_tilt = max_tilt.max(tilt);
        assert!(qvel[2..].iter().all(|&v| v == 0.0), "{qvel:?}");
        let target = env.task().target(env.sim());
        assert!(within(target[0], -0.2, 0.2) && target[2] == 0.03);
        assert!(env.task().last_reset_contact_free() && env.sim().ncon() == 0);
        tries.push(env.task().last_reset_tries());
    });
    let mean = tries.iter().sum::<u32>() as f64 / tries.len() as f64;
    eprintln!(
        "reacher-push: mean reset tries {mean:.2}, max {}, max tilt {max_tilt:.3} rad over {RESETS} resets",
        tries.iter().max().unwrap()
    );
    // Facts sheet: mean about 15 tries, accepted angles within about 0.29 rad of axis-aligned.
    assert!(within(mean, 8.0, 25.0), "mean tries {mean}");
    assert!(*tries.iter().max().unwrap() < MAX_RESET_TRIES);
    assert!(max_tilt < 0.3, "max tilt {max_tilt}");
}

#[test]
fn pusher_resets_place_the_cylinder_away_from_the_goal() {
    let mut env = ArmEnv::new(ArmKind::Pusher).unwrap();
    for_each_reset(&mut env, |env, obs| {
        let (qpos, qvel) = (env.sim().qpos(), env.sim().qvel());
        assert!(qpos[..7].iter().all(|&q| q == 0.0));
        let c = [qpos[7], qpos[8]];
        assert!(within(c[0], -0.3, 0.0) && within(c[1], -0.2, 0.2), "{c:?}");
        assert!((c[0] * c[0] + c[1] * c[1]).sqrt() > 0.17, "{c:?}");
        assert_eq!(&qpos[9..], &[0.0, 0.0]);
        assert!(qvel[..7].iter().all(|&v| within(v, -0.005, 0.005)));
        assert!(qvel[7..].iter().all(|&v| v == 0.0));
        // Goal fixed at (0.45, −0.05, −0.323); object at (0.45 + c[1], −0.05 + c[0], −0.275).
        assert_eq!(&obs[20..23], &[0.45f32, -0.05, -0.323]);
        assert_eq!(obs[17], (0.45 + c[1]) as f32);
        assert_eq!(obs[18], (-0.05 + c[0]) as f32);
    });
}

#[test]
fn striker_resets_draw_the_goal_and_face_it_to_the_ball() {
    let mut env = ArmEnv::new(ArmKind::Striker).unwrap();
    for_each_reset(&mut env, |env, _| {
        let (qpos, qvel) = (env.sim().qpos(), env.sim().qvel());
        assert!(qpos[..7].iter().all(|&q| q == 0.0));
        assert_eq!(&qpos[7..9], &[-0.175, 0.5]);
        let goal = [qpos[9], qpos[10]];
        assert!(
            within(goal[0], 0.15, 0.7) && within(goal[1], 0.1, 1.0),
            "{goal:?}"
        );
        assert!(((0.5 - goal[0]).powi(2) + (-0.175 - goal[1]).powi(2)).sqrt() > 0.17);
        assert_eq!(qpos[11], -0.323);
        // The original divides by 3.14, not π.
        #[allow(clippy::approx_constant)]
        let expected_qz = -((0.5 - goal[0]) / (-0.175 - goal[1] + 1e-8)).atan() / 3.14;
        assert_eq!(
            (qpos[12], qpos[13], qpos[14], qpos[15]),
            (1.0, 0.0, 0.0, expected_qz)
        );
        assert!(qvel[..7].iter().all(|&v| within(v, -0.1, 0.1)));
        assert!(qvel[7..].iter().all(|&v| v == 0.0));
        let s = env.task().strike_state();
        assert!(!s.striked && s.min_strike_dist == f64::INFINITY);
    });
}

#[test]
fn thrower_resets_move_only_the_goal() {
    let mut env = ArmEnv::new(ArmKind::Thrower).unwrap();
    let qpos0 = env.sim().model_qpos0().to_vec();
    for_each_reset(&mut env, |env, obs| {
        let (qpos, qvel) = (env.sim().qpos(), env.sim().qvel());
        assert!(qpos[..7].iter().all(|&q| q == 0.0));
        assert!(within(qpos[7], -0.3, 0.3) && within(qpos[8], -0.3, 0.3));
        // The ball starts at its XML position (0.5, −0.8, 0.275), in the basket.
        assert_eq!(&qpos[9..], &qpos0[9..]);
        assert_eq!(&obs[17..20], &[0.5f32, -0.8, 0.275]);
        assert!(qvel[..7].iter().all(|&v| within(v, -0.005, 0.005)));
        assert!(qvel[7..].iter().all(|&v| v == 0.0));
        assert!(!env.task().throw_state().hit);
    });
}

#[test]
fn maze_resets_start_near_every_open_cell() {
    for kind in [MazeKind::Medium, MazeKind::Large, MazeKind::Ultra] {
        let mut env = MazeEnv::new(kind).unwrap();
        let cells = env.task().layout().reset_cells.clone();
        let mut seen = vec![false; cells.len()];
        let mut velocities = Vec::new();
        for i in 0..3000u64 {
            env.reset(if i == 0 { Some(3) } else { None });
            let (qpos, qvel) = (env.sim().qpos(), env.sim().qvel());
            let cell = (qpos[0].round() as usize, qpos[1].round() as usize);
            let idx = cells
                .iter()
                .position(|&c| c == cell)
                .unwrap_or_else(|| panic!("{kind:?}: {qpos:?} is no reset cell"));
            assert!(
                (qpos[0] - cell.0 as f64).abs() <= 0.1 && (qpos[1] - cell.1 as f64).abs() <= 0.1
            );
            seen[idx] = true;
            velocities.extend_from_slice(qvel);
        }
        assert!(
            seen.iter().all(|&s| s),
            "{kind:?}: some reset cells never drawn"
        );
        // qvel ~ N(0, 0.1²): sample mean near 0, standard deviation near 0.1.
        let n = velocities.len() as f64;
        let mean = velocities.iter().sum::<f64>() / n;
        let std = (velocities.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(
            mean.abs() < 0.01 && (std - 0.1).abs() < 0.005,
            "{kind:?}: mean {mean} std {std}"
        );
        assert_eq!(
            env.task().target(),
            [
                cells.last().unwrap().0 as f64,
                cells.last().unwrap().1 as f64
            ]
        );
    }
}
