//! The gym-v2 7-DoF arm family ("arm3d"): Euler, dt 0.01 × 5, 100 steps. Facts sheet
//! sections 4–6.
//!
//! - `pusher`: push a near-massless cylinder to a fixed goal, no gravity.
//!   `r = −‖obj − goal‖ − 0.1 Σa² − 0.5‖obj − tip‖`.
//! - `striker`: strike a ball into a heavy, walled goal, no gravity.
//!   `r = −3 min_t‖obj − goal‖ − 0.1 Σa² + 0.5 r_near`, with `r_near = −‖obj − strike_pos‖`
//!   once the paddle has come within 0.1 of the ball, `−‖obj − tip‖` before.
//! - `thrower`: throw a ball from a basket into a box, under gravity.
//!   `r = −‖hit_xy − goal_xy‖ − 0.002 Σa²`, with `hit` the ball's position when it first went
//!   below z = −0.25, or the current ball position before that.
//!
//! All rewards use the state *before* the physics step. Observations are
//! `[qpos[0:7], qvel[0:7], xpos(tip), xpos(object), xpos(goal)]` (23 values).
//!
//! # The latches
//! In the originals `strike_pos` and `hit_loc` alias live MuJoCo memory, so they follow the tip
//! and the ball at every step and the latch has no effect. By default we implement the evident
//! intent, a copy of the position at the moment of the strike or hit;
//! [`ArmEnv::with_live_view_latch`] restores the original behaviour.

use std::sync::Arc;

use mujoco_rs::prelude::MjModel;
use rand_chacha::ChaCha8Rng;

use super::{EnvError, MujocoEnv, Sim, StaticSpec, Task, dist3, sum_sq, uniform};

/// Which of the three arms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmKind {
    Pusher,
    Striker,
    Thrower,
}

impl ArmKind {
    pub fn name(self) -> &'static str {
        match self {
            ArmKind::Pusher => "pusher",
            ArmKind::Striker => "striker",
            ArmKind::Thrower => "thrower",
        }
    }

    /// The MJCF text (files in `actors/models/`, compiled into the binary).
    pub fn xml(self) -> &'static str {
        match self {
            ArmKind::Pusher => include_str!("../../models/pusher.xml"),
            ArmKind::Striker => include_str!("../../models/striker.xml"),
            ArmKind::Thrower => include_str!("../../models/thrower.xml"),
        }
    }

    /// (nq, nv): 7 arm joints, then the object and goal joints.
    fn sizes(self) -> (usize, usize) {
        match self {
            // obj y, x; goal y, x.
            ArmKind::Pusher => (11, 11),
            // obj y, x; goal free joint (7 qpos, 6 qvel).
            ArmKind::Striker => (16, 15),
            // goal y, x; ball free joint.
            ArmKind::Thrower => (16, 15),
        }
    }

    /// The bodies whose positions the observation ends with: (tip, object, goal).
    fn body_names(self) -> [&'static str; 3] {
        match self {
            ArmKind::Pusher | ArmKind::Striker => ["tips_arm", "object", "goal"],
            ArmKind::Thrower => ["r_wrist_roll_link", "ball", "goal"],
        }
    }
}

/// Striker's episode state: the closest the ball has come to the goal, and the strike latch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StrikeState {
    /// min over the episode's steps of ‖obj − goal‖; +∞ at reset.
    pub min_strike_dist: f64,
    /// Whether the paddle has come within 0.1 of the ball.
    pub striked: bool,
    /// The tip position copied at the strike (meaningful once `striked`).
    pub strike_pos: [f64; 3],
}

/// Thrower's episode state: the hit latch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrowState {
    /// Whether the ball has gone below z = −0.25.
    pub hit: bool,
    /// The ball position copied at the hit (meaningful once `hit`).
    pub hit_loc: [f64; 3],
}

/// The arm task state.
pub struct Arm {
    kind: ArmKind,
    tip: usize,
    object: usize,
    goal: usize,
    /// Reproduce the originals' aliasing: the latched position follows the live one.
    live_view_latch: bool,
    strike: StrikeState,
    throw: ThrowState,
    qpos_buf: Vec<f64>,
    qvel_buf: Vec<f64>,
}

/// An arm env: [`MujocoEnv`] with the [`Arm`] task.
pub type ArmEnv = MujocoEnv<Arm>;

impl ArmEnv {
    /// Compiles the model of `kind` and builds the env.
    pub fn new(kind: ArmKind) -> Result<Self, EnvError> {
        let model = MjModel::from_xml_string(kind.xml()).map_err(|source| EnvError::Model {
            env: kind.name(),
            source,
        })?;
        Self::with_model(kind, Arc::new(model))
    }

    /// Builds the env on `model`, compiled from `kind`'s MJCF (shared with other envs).
    pub fn with_model(kind: ArmKind, model: Arc<MjModel>) -> Result<Self, EnvError> {
        let static_spec = StaticSpec::find(kind.name())?;
        let (nq, nv) = kind.sizes();
        MujocoEnv::build(static_spec, model, nq, nv, |sim| {
            let [tip, object, goal] = kind.body_names();
            Ok(Arm {
                kind,
                tip: sim.body_id(tip)?,
                object: sim.body_id(object)?,
                goal: sim.body_id(goal)?,
                live_view_latch: false,
                strike: StrikeState::fresh(),
                throw: ThrowState::fresh(),
                qpos_buf: vec![0.0; nq],
                qvel_buf: vec![0.0; nv],
            })
        })
    }

    /// Reproduces the originals' live-view quirk: Striker's `strike_pos` and Thrower's
    /// `hit_loc` follow the current tip and ball positions instead of being latched copies.
    pub fn with_live_view_latch(mut self) -> Self {
        self.task.live_view_latch = true;
        self
    }
}

impl StrikeState {
    fn fresh() -> Self {
        StrikeState {
            min_strike_dist: f64::INFINITY,
            striked: false,
            strike_pos: [0.0; 3],
        }
    }
}

impl ThrowState {
    fn fresh() -> Self {
        ThrowState {
            hit: false,
            hit_loc: [0.0; 3],
        }
    }
}

impl Arm {
    /// Striker's latch and running minimum.
    pub fn strike_state(&self) -> StrikeState {
        self.strike
    }

    /// Thrower's latch.
    pub fn throw_state(&self) -> ThrowState {
        self.throw
    }

    /// The pre-step reward at the current state, updating the latches (gym's order).
    #[inline]
    fn reward(&mut self, sim: &Sim, action: &[f32]) -> f64 {
        let ctrl_cost = sum_sq(action);
        match self.kind {
            ArmKind::Pusher => {
                let obj = sim.xpos(self.object);
                let reward_near = -dist3(obj, sim.xpos(self.tip));
                let reward_dist = -dist3(obj, sim.xpos(self.goal));
                reward_dist - 0.1 * ctrl_cost + 0.5 * reward_near
            }
            ArmKind::Striker => {
                let obj = sim.xpos(self.object);
                let tip = sim.xpos(self.tip);
                let dist_tip = dist3(obj, tip);
                let dist_goal = dist3(obj, sim.xpos(self.goal));
                self.strike.min_strike_dist = self.strike.min_strike_dist.min(dist_goal);
                if dist_tip < 0.1 {
                    self.strike.striked = true;
                    self.strike.strike_pos = tip;
                }
                let reward_near = if self.strike.striked {
                    let strike_pos = if self.live_view_latch {
                        tip
                    } else {
                        self.strike.strike_pos
                    };
                    -dist3(obj, strike_pos)
                } else {
                    -dist_tip
                };
                -3.0 * self.strike.min_strike_dist - 0.1 * ctrl_cost + 0.5 * reward_near
            }
            ArmKind::Thrower => {
                let ball = sim.xpos(self.object);
                let goal = sim.xpos(self.goal);
                if !self.throw.hit && ball[2] < -0.25 {
                    self.throw.hit = true;
                    self.throw.hit_loc = ball;
                }
                let at = if self.throw.hit && !self.live_view_latch {
                    self.throw.hit_loc
                } else {
                    ball
                };
                let reward_dist = -((at[0] - goal[0]).powi(2) + (at[1] - goal[1]).powi(2)).sqrt();
                reward_dist - 0.002 * ctrl_cost
            }
        }
    }
}

impl Task for Arm {
    fn reset_model(&mut self, sim: &mut Sim, rng: &mut ChaCha8Rng) {
        // qpos = init_qpos (the model's qpos0: the arm at 0, the goal's free joint at its body
        // pose, the ball at its XML position).
        self.qpos_buf.copy_from_slice(sim.model_qpos0());
        self.strike = StrikeState::fresh();
        self.throw = ThrowState::fresh();
        let qvel_noise;
        match self.kind {
            ArmKind::Pusher => {
                let cylinder = loop {
                    let c = [uniform(rng, -0.3, 0.0), uniform(rng, -0.2, 0.2)];
                    if (c[0] * c[0] + c[1] * c[1]).sqrt() > 0.17 {
                        break c;
                    }
                };
                // (obj_slidey, obj_slidex) = cylinder; the goal joints stay at 0.
                self.qpos_buf[7] = cylinder[0];
                self.qpos_buf[8] = cylinder[1];
                self.qpos_buf[9] = 0.0;
                self.qpos_buf[10] = 0.0;
                qvel_noise = 0.005;
            }
            ArmKind::Striker => {
                let ball = [0.5, -0.175];
                let goal = loop {
                    let g = [uniform(rng, 0.15, 0.7), uniform(rng, 0.1, 1.0)];
                    if ((ball[0] - g[0]).powi(2) + (ball[1] - g[1]).powi(2)).sqrt() > 0.17 {
                        break g;
                    }
                };
                // (obj_slidey, obj_slidex) = (ball y, ball x).
                self.qpos_buf[7] = ball[1];
                self.qpos_buf[8] = ball[0];
                // The goal's free joint: world x, y (z stays at its qpos0).
                self.qpos_buf[9] = goal[0];
                self.qpos_buf[10] = goal[1];
                // Quaternion z component, as the original writes it (not normalised; MuJoCo
                // normalises it where it uses it).
                let diff = [ball[0] - goal[0], ball[1] - goal[1]];
                let angle = -(diff[0] / (diff[1] + 1e-8)).atan();
                // The original divides by 3.14, not π; kept.
                #[allow(clippy::approx_constant)]
                let original_pi = 3.14;
                self.qpos_buf[15] = angle / original_pi;
                qvel_noise = 0.1;
            }
            ArmKind::Thrower => {
                // (goal_slidey, goal_slidex).
                self.qpos_buf[7] = uniform(rng, -0.3, 0.3);
                self.qpos_buf[8] = uniform(rng, -0.3, 0.3);
                qvel_noise = 0.005;
            }
        }
        for v in self.qvel_buf.iter_mut() {
            *v = uniform(rng, -qvel_noise, qvel_noise);
        }
        // Only the arm moves at reset.
        self.qvel_buf[7..].fill(0.0);
        sim.set_state(&self.qpos_buf, &self.qvel_buf)
            .expect("reset buffers are sized from the model");
    }

    #[inline]
    fn step(&mut self, sim: &mut Sim, action: &[f32]) -> f32 {
        let reward = self.reward(sim, action);
        sim.set_ctrl(action);
        sim.simulate();
        reward as f32
    }

    #[inline]
    fn observe(&self, sim: &Sim, obs: &mut [f32]) {
        let qpos = sim.qpos();
        let qvel = sim.qvel();
        for i in 0..7 {
            obs[i] = qpos[i] as f32;
            obs[7 + i] = qvel[i] as f32;
        }
        for (k, body) in [self.tip, self.object, self.goal].into_iter().enumerate() {
            let p = sim.xpos(body);
            for i in 0..3 {
                obs[14 + 3 * k + i] = p[i] as f32;
            }
        }
    }
}
