//! Each reward formula at hand-set states, against values computed by hand from the model's
//! geometry (facts sheet positions), not read back from MuJoCo.

use std::f64::consts::FRAC_PI_2;

use actors::envs::Env;
use actors::envs::arm::{ArmEnv, ArmKind};
use actors::envs::maze::{MazeEnv, MazeKind};
use actors::envs::reacher::{ReacherEnv, ReacherKind};

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Rewards leave as f32: compare at f32 precision.
fn assert_reward(found: f32, expected: f64, what: &str) {
    let tol = 1e-5 * expected.abs().max(1.0);
    assert!(
        (found as f64 - expected).abs() <= tol,
        "{what}: reward {found}, expected {expected} (by hand)"
    );
}

#[test]
fn reacher_vertical_reward_is_minus_distance_minus_control() {
    let mut env = ReacherEnv::new(ReacherKind::Vertical).unwrap();
    env.reset(Some(0));
    let action = [0.5f32, -0.2];
    let ctrl = 0.25 + 0.04;

    // Arm straight along +x: the fingertip is at (0.2 + 0.21, 0, 0.25).
    env.set_state(&[0.0, 0.0], &[0.0, 0.0]).unwrap();
    let obs = env.set_target(0.1, 0.3).to_vec();
    let tip = [0.41, 0.0, 0.25];
    let target = [0.1, 0.0, 0.3];
    let r = env.step(&action).unwrap().reward;
    assert_reward(r, -norm(&sub(tip, target)) - ctrl, "arm along x");
    // The observation at that state: cos, sin, target (x, z), qvel, tip − target.
    let expected_obs = [1.0, 1.0, 0.0, 0.0, 0.1, 0.3, 0.0, 0.0, 0.31, 0.0, -0.05];
    for (i, (&o, &e)) in obs.iter().zip(&expected_obs).enumerate() {
        assert!((o as f64 - e).abs() < 1e-6, "obs[{i}] = {o}, expected {e}");
    }

    // joint0 = π/2 about −y turns the arm straight up: the tip is at (0, 0, 0.25 + 0.41).
    env.set_state(&[FRAC_PI_2, 0.0], &[0.0, 0.0]).unwrap();
    let r = env.step(&[0.0, 0.0]).unwrap().reward;
    assert_reward(
        r,
        -norm(&sub([0.0, 0.0, 0.66], target)),
        "arm up, zero action",
    );

    // joint1 = π/2 folds the second link up: the tip is at (0.2, 0, 0.25 + 0.21).
    env.set_state(&[0.0, FRAC_PI_2], &[0.0, 0.0]).unwrap();
    let r = env.step(&action).unwrap().reward;
    assert_reward(r, -norm(&sub([0.2, 0.0, 0.46], target)) - ctrl, "elbow up");
}

#[test]
fn reacher_turn_reward_uses_the_spinner_tip() {
    let mut env = ReacherEnv::new(ReacherKind::Turn).unwrap();
    env.reset(Some(0));
    let target = [0.5, 0.0, 0.25];
    let action = [1.0f32, 0.5];
    let ctrl = 1.25;

    // Arm up (out of the spinner's way), spinner at 0: its tip site is 0.14 above its centre.
    env.set_state(&[FRAC_PI_2, 0.0, 0.0], &[0.0; 3]).unwrap();
    let obs = env.set_target(target[0], target[2]).to_vec();
    let tip = [0.35, 0.0, 0.39];
    let r = env.step(&action).unwrap().reward;
    assert_reward(
        r,
        -10.0 * norm(&sub(tip, target)) - 0.5 * ctrl,
        "spinner at 0",
    );
    assert!(
        (obs[9] as f64 - 0.35).abs() < 1e-6 && (obs[10] as f64 - 0.39).abs() < 1e-6,
        "{obs:?}"
    );

    // Spinner at π/2 about −y: its local z points to −x, so the tip is at (0.21, 0, 0.25).
    env.set_state(&[FRAC_PI_2, 0.0, FRAC_PI_2], &[0.0; 3])
        .unwrap();
    let r = env.step(&action).unwrap().reward;
    assert_reward(
        r,
        -10.0 * norm(&sub([0.21, 0.0, 0.25], target)) - 0.5 * ctrl,
        "spinner at π/2",
    );
}

#[test]
fn reacher_push_reward_weighs_box_to_target_and_tip_to_box() {
    let mut env = ReacherEnv::new(ReacherKind::Push).unwrap();
    env.reset(Some(0));
    // Arm up; box at x 0.1, z 0.04, angle 0.
    env.set_state(&[FRAC_PI_2, 0.0, 0.1, 0.04, 0.0], &[0.0; 5])
        .unwrap();
    env.set_target(-0.1, 0.03);
    let (tip, box_pos, target) = ([0.0, 0.0, 0.66], [0.1, 0.0, 0.04], [-0.1, 0.0, 0.03]);
    let action = [-0.3f32, 0.4];
    let r = env.step(&action).unwrap().reward;
    let expected =
        -10.0 * norm(&sub(box_pos, target)) - 0.5 * norm(&sub(tip, box_pos)) - (0.09 + 0.16);
    assert_reward(r, expected, "push");
}

/// Pusher/Striker: at q = 0 the wrist-roll origin (= tips_arm) is at (0.1 + 0.4 + 0.321, −0.6, 0).
const ARM3D_TIP_AT_ZERO: [f64; 3] = [0.821, -0.6, 0.0];

#[test]
fn pusher_reward_is_distance_control_and_near_terms() {
    let mut env = ArmEnv::new(ArmKind::Pusher).unwrap();
    env.reset(Some(0));
    let mut qpos = [0.0; 11];
    qpos[7] = -0.1; // obj_slidey
    qpos[8] = 0.05; // obj_slidex
    qpos[9] = 0.02; // goal_slidey
    qpos[10] = -0.03; // goal_slidex
    env.set_state(&qpos, &[0.0; 11]).unwrap();
    let obj = [0.45 + 0.05, -0.05 - 0.1, -0.275];
    let goal = [0.45 - 0.03, -0.05 + 0.02, -0.323];
    let action = [1.0f32, -1.0, 0.5, 0.0, 0.0, 2.0, -2.0];
    let ctrl: f64 = action.iter().map(|&a| (a as f64).powi(2)).sum();
    let r = env.step(&action).unwrap().reward;
    let expected = -norm(&sub(obj, goal)) - 0.1 * ctrl - 0.5 * norm(&sub(obj, ARM3D_TIP_AT_ZERO));
    assert_reward(r, expected, "pusher");
}

/// Striker state: arm angles with only the shoulder lift set, ball slides, goal at (gx, gy).
fn striker_qpos(lift: f64, ball: [f64; 2], goal: [f64; 2]) -> [f64; 16] {
    let mut q = [0.0; 16];
    q[1] = lift;
    q[7] = ball[1]; // obj_slidey
    q[8] = ball[0]; // obj_slidex
    q[9] = goal[0];
    q[10] = goal[1];
    q[11] = -0.323;
    q[12] = 1.0;
    q
}

/// tips_arm after a shoulder lift of `lift` (about +y, at (0.1, −0.6, 0), lever 0.721).
fn striker_tip(lift: f64) -> [f64; 3] {
    [0.1 + 0.721 * lift.cos(), -0.6, -0.721 * lift.sin()]
}

fn striker_rewards(live_view: bool) -> (Vec<f32>, Vec<f64>) {
    let mut env = ArmEnv::new(ArmKind::Striker).unwrap();
    if live_view {
        env = env.with_live_view_latch();
    }
    env.reset(Some(0));
    let goal = [0.4, 0.6];
    let goal3 = [goal[0], goal[1], -0.323];
    let mut found = Vec::new();
    let mut expected = Vec::new();

    // 1. Arm at 0, ball at its start (0.5, −0.175): far from the paddle, not striked.
    let ball1 = [0.5, -0.175, -0.27];
    env.set_state(&striker_qpos(0.0, [ball1[0], ball1[1]], goal), &[0.0; 15])
        .unwrap();
    found.push(env.step(&[0.0; 7]).unwrap().reward);
    let d_goal1 = norm(&sub(ball1, goal3));
    let mut min_dist = d_goal1;
    expected.push(-3.0 * min_dist + 0.5 * -norm(&sub(ball1, ARM3D_TIP_AT_ZERO)));
    assert!(!env.task().strike_state().striked);

    // 2. Lift the arm so that the tip comes down to z = −0.27 and put the ball 0.054 from it.
    let lift = (0.27f64 / 0.721).asin();
    let tip2 = striker_tip(lift);
    let ball2 = [tip2[0] + 0.05, tip2[1] + 0.02, -0.27];
    env.set_state(&striker_qpos(lift, [ball2[0], ball2[1]], goal), &[0.0; 15])
        .unwrap();
    let action = [0.5f32, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
    found.push(env.step(&action).unwrap().reward);
    min_dist = min_dist.min(norm(&sub(ball2, goal3)));
    expected.push(-3.0 * min_dist - 0.1 * 1.25 + 0.5 * -norm(&sub(ball2, tip2)));
    assert!(env.task().strike_state().striked);

    // 3. Arm back at 0; the ball stays. Latched: the near term measures from the strike
    // position; live view: from the current tip.
    env.set_state(&striker_qpos(0.0, [ball2[0], ball2[1]], goal), &[0.0; 15])
        .unwrap();
    found.push(env.step(&[0.0; 7]).unwrap().reward);
    let from = if live_view { ARM3D_TIP_AT_ZERO } else { tip2 };
    expected.push(-3.0 * min_dist + 0.5 * -norm(&sub(ball2, from)));
    (found, expected)
}

#[test]
fn striker_reward_latches_a_copy_of_the_strike_position() {
    let (found, expected) = striker_rewards(false);
    for (i, (&f, &e)) in found.iter().zip(&expected).enumerate() {
        assert_reward(f, e, &format!("striker step {i}"));
    }
}

#[test]
fn striker_live_view_flag_reproduces_the_original_quirk() {
    let (latched, _) = striker_rewards(false);
    let (found, expected) = striker_rewards(true);
    for (i, (&f, &e)) in found.iter().zip(&expected).enumerate() {
        assert_reward(f, e, &format!("striker (live view) step {i}"));
    }
    // The two agree until the arm moves away from the strike position.
    assert_eq!(latched[..2], found[..2]);
    assert_ne!(latched[2], found[2]);
}

/// Thrower state: arm at 0, goal slides (y, x), ball free joint at `ball`.
fn thrower_qpos(goal_slides: [f64; 2], ball: [f64; 3]) -> [f64; 16] {
    let mut q = [0.0; 16];
    q[7] = goal_slides[0];
    q[8] = goal_slides[1];
    q[9..12].copy_from_slice(&ball);
    q[12] = 1.0;
    q
}

fn thrower_rewards(live_view: bool) -> (Vec<f32>, Vec<f64>) {
    let mut env = ArmEnv::new(ArmKind::Thrower).unwrap();
    if live_view {
        env = env.with_live_view_latch();
    }
    env.reset(Some(0));
    let slides = [0.1, -0.2];
    let goal_xy = [0.575 - 0.2, 0.5 + 0.1];
    let dist_xy = |p: [f64; 3]| ((p[0] - goal_xy[0]).powi(2) + (p[1] - goal_xy[1]).powi(2)).sqrt();
    let mut found = Vec::new();
    let mut expected = Vec::new();

    // 1. Ball in the air: the current ball position counts.
    let ball1 = [0.3, 0.2, 0.1];
    env.set_state(&thrower_qpos(slides, ball1), &[0.0; 15])
        .unwrap();
    let action = [10.0f32, 0.0, 0.0, 0.0, 0.0, 0.0, -15.0];
    found.push(env.step(&action).unwrap().reward);
    expected.push(-dist_xy(ball1) - 0.002 * 325.0);
    assert!(!env.task().throw_state().hit);

    // 2. Ball below z = −0.25: it hits here.
    let ball2 = [0.4, 0.55, -0.26];
    env.set_state(&thrower_qpos(slides, ball2), &[0.0; 15])
        .unwrap();
    found.push(env.step(&[0.0; 7]).unwrap().reward);
    expected.push(-dist_xy(ball2));
    assert!(env.task().throw_state().hit);

    // 3. Ball elsewhere: latched, the hit location still counts; live view, the ball does.
    let ball3 = [0.9, 0.1, -0.3];
    env.set_state(&thrower_qpos(slides, ball3), &[0.0; 15])
        .unwrap();
    found.push(env.step(&[0.0; 7]).unwrap().reward);
    expected.push(-dist_xy(if live_view { ball3 } else { ball2 }));
    (found, expected)
}

#[test]
fn thrower_reward_latches_a_copy_of_the_hit_location() {
    let (found, expected) = thrower_rewards(false);
    for (i, (&f, &e)) in found.iter().zip(&expected).enumerate() {
        assert_reward(f, e, &format!("thrower step {i}"));
    }
}

#[test]
fn thrower_live_view_flag_reproduces_the_original_quirk() {
    let (found, expected) = thrower_rewards(true);
    for (i, (&f, &e)) in found.iter().zip(&expected).enumerate() {
        assert_reward(f, e, &format!("thrower (live view) step {i}"));
    }
}

#[test]
fn maze_reward_is_sparse_and_computed_after_the_step() {
    let mut env = MazeEnv::new(MazeKind::Medium).unwrap();
    env.reset(Some(0));
    let goal = env.task().target();
    assert_eq!(goal, [6.0, 6.0]);

    // At the goal, at rest, no push: still within 0.5 after the step.
    env.set_state(&goal, &[0.0, 0.0]).unwrap();
    assert_eq!(env.step(&[0.0, 0.0]).unwrap().reward, 1.0);
    // 0.45 away: inside; 0.6 away: outside.
    env.set_state(&[goal[0] - 0.45, goal[1]], &[0.0, 0.0])
        .unwrap();
    assert_eq!(env.step(&[0.0, 0.0]).unwrap().reward, 1.0);
    env.set_state(&[goal[0] - 0.6, goal[1]], &[0.0, 0.0])
        .unwrap();
    assert_eq!(env.step(&[0.0, 0.0]).unwrap().reward, 0.0);

    // After the step, not before: 0.502 away moving toward the goal at 1 m/s arrives within
    // 0.5 during the step (0.01 m), so the post-step reward is 1 while the pre-step state is out.
    env.set_state(&[goal[0] - 0.502, goal[1]], &[1.0, 0.0])
        .unwrap();
    assert_eq!(env.step(&[0.0, 0.0]).unwrap().reward, 1.0);
    // And the reverse: 0.498 away moving off at 1 m/s leaves during the step.
    env.set_state(&[goal[0] - 0.498, goal[1]], &[-1.0, 0.0])
        .unwrap();
    assert_eq!(env.step(&[0.0, 0.0]).unwrap().reward, 0.0);
}

#[test]
fn maze_dynamics_clip_velocity_and_damp_implicitly() {
    let mut env = MazeEnv::new(MazeKind::Large).unwrap();
    env.reset(Some(0));
    let mass = 4.0 / 3.0 * std::f64::consts::PI * 0.1f64.powi(3) * 1000.0;
    // Cell (1, 1) of the large maze is open; from rest, ctrl (1, 0) for one step: Euler with
    // implicit damping gives v = gear·u·h / (m + h·b) (facts sheet: 0.23816).
    env.set_state(&[1.0, 1.0], &[0.0, 0.0]).unwrap();
    let obs = env.step(&[1.0, 0.0]).unwrap().obs.to_vec();
    let v = 100.0 * 0.01 / (mass + 0.01);
    assert!(
        (obs[2] as f64 - v).abs() < 1e-6 && (v - 0.23816).abs() < 1e-5,
        "{obs:?} vs {v}"
    );
    // Actions beyond ±1 are clipped to ±1 (D4RL clips before the step).
    env.set_state(&[1.0, 1.0], &[0.0, 0.0]).unwrap();
    let obs2 = env.step(&[7.0, 0.0]).unwrap().obs.to_vec();
    assert_eq!(obs, obs2);
    // A velocity of 10 is clipped to 5 before the step, then damped: v = 5·m / (m + h·b).
    env.set_state(&[3.0, 3.0], &[10.0, -10.0]).unwrap();
    let obs = env.step(&[0.0, 0.0]).unwrap().obs.to_vec();
    let v = 5.0 * mass / (mass + 0.01);
    assert!(
        (obs[2] as f64 - v).abs() < 1e-5 && (obs[3] as f64 + v).abs() < 1e-5,
        "{obs:?} vs {v}"
    );
}
