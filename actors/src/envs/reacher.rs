//! The DynE reacher family: a 2-DoF arm (links 0.2 m, gear 200, armature 1, damping 1) in the
//! vertical x–z plane under gravity, in a four-plane arena. Facts sheet sections 1–3.
//!
//! - `reacher-vertical`: reach a target. `r = −‖tip − target‖ − Σa²`.
//! - `reacher-turn`: turn a damped spinner so its tip site reaches a target on a circle of
//!   radius 0.15 around the spinner. `r = −10‖tip_site − target‖ − 0.5 Σa²`.
//! - `reacher-push`: push a box (x, z slides and a hinge) toward a target on the floor.
//!   `r = −10‖box − target‖ − 0.5‖tip − box‖ − Σa²`.
//!
//! All rewards use the state *before* the physics step. Resets draw the whole state (the joint
//! angles from U(−π, π)) and reject any draw in contact (`ncon > 0` after `mj_forward`), up to
//! 1000 tries; see the [module docs](super) for the shared decisions.

use rand_chacha::ChaCha8Rng;

use super::{EnvError, MujocoEnv, Sim, StaticSpec, Task, dist3, sum_sq, uniform};
use mujoco_rs::prelude::MjModel;
use std::sync::Arc;

use std::f64::consts::PI;

/// Tries of the contact-rejection loop before the last draw is kept.
pub const MAX_RESET_TRIES: u32 = 1000;

/// Which of the three reachers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReacherKind {
    Vertical,
    Turn,
    Push,
}

impl ReacherKind {
    pub fn name(self) -> &'static str {
        match self {
            ReacherKind::Vertical => "reacher-vertical",
            ReacherKind::Turn => "reacher-turn",
            ReacherKind::Push => "reacher-push",
        }
    }

    /// The MJCF text (files in `actors/models/`, compiled into the binary).
    pub fn xml(self) -> &'static str {
        match self {
            ReacherKind::Vertical => include_str!("../../models/reacher_vertical.xml"),
            ReacherKind::Turn => include_str!("../../models/reacher_turn.xml"),
            ReacherKind::Push => include_str!("../../models/reacher_push.xml"),
        }
    }

    fn nq(self) -> usize {
        match self {
            ReacherKind::Vertical => 2,
            ReacherKind::Turn => 3,
            ReacherKind::Push => 5,
        }
    }
}

/// The reacher task state: ids resolved once, plus reset statistics.
pub struct Reacher {
    kind: ReacherKind,
    fingertip: usize,
    target: usize,
    target_mocap: usize,
    /// `reacher-turn` only: the spinner's tip site.
    tip_site: Option<usize>,
    /// `reacher-push` only: the box body.
    box_body: Option<usize>,
    /// Tries the last reset needed (1 = the first draw was contact-free).
    last_reset_tries: u32,
    /// Whether the last reset found a contact-free draw within [`MAX_RESET_TRIES`].
    last_reset_contact_free: bool,
    qpos_buf: Vec<f64>,
    qvel_buf: Vec<f64>,
}

/// A reacher env: [`MujocoEnv`] with the [`Reacher`] task.
pub type ReacherEnv = MujocoEnv<Reacher>;

impl ReacherEnv {
    /// Compiles the model of `kind` and builds the env.
    pub fn new(kind: ReacherKind) -> Result<Self, EnvError> {
        let model = MjModel::from_xml_string(kind.xml()).map_err(|source| EnvError::Model {
            env: kind.name(),
            source,
        })?;
        Self::with_model(kind, Arc::new(model))
    }

    /// Builds the env on `model`, compiled from `kind`'s MJCF (shared with other envs).
    pub fn with_model(kind: ReacherKind, model: Arc<MjModel>) -> Result<Self, EnvError> {
        let static_spec = StaticSpec::find(kind.name())?;
        let nq = kind.nq();
        MujocoEnv::build(static_spec, model, nq, nq, |sim| {
            let target = sim.body_id("target")?;
            Ok(Reacher {
                kind,
                fingertip: sim.body_id("fingertip")?,
                target,
                target_mocap: sim.mocap_id(target)?,
                tip_site: match kind {
                    ReacherKind::Turn => Some(sim.site_id("tip")?),
                    _ => None,
                },
                box_body: match kind {
                    ReacherKind::Push => Some(sim.body_id("box0")?),
                    _ => None,
                },
                last_reset_tries: 0,
                last_reset_contact_free: false,
                qpos_buf: vec![0.0; nq],
                qvel_buf: vec![0.0; nq],
            })
        })
    }

    /// Moves the target to world (x, 0.0, z) and re-runs `mj_forward` (the original edits
    /// `model.body_pos[-1]`). Takes effect for the next reward.
    pub fn set_target(&mut self, x: f64, z: f64) -> &[f32] {
        let mocap = self.task.target_mocap;
        self.sim.set_mocap_pos(mocap, [x, 0.0, z]);
        self.sim.data.forward();
        self.task.observe(&self.sim, &mut self.obs);
        &self.obs
    }
}

impl Reacher {
    /// Target position (x, y, z) as the env last set it.
    pub fn target(&self, sim: &Sim) -> [f64; 3] {
        sim.mocap_pos(self.target_mocap)
    }

    /// Tries the last reset needed.
    pub fn last_reset_tries(&self) -> u32 {
        self.last_reset_tries
    }

    /// Whether the last reset found a contact-free state.
    pub fn last_reset_contact_free(&self) -> bool {
        self.last_reset_contact_free
    }

    /// One draw of the reset distribution: state and target, not yet applied.
    fn draw(&mut self, rng: &mut ChaCha8Rng) -> [f64; 3] {
        for q in self.qpos_buf.iter_mut() {
            *q = uniform(rng, -PI, PI);
        }
        let target = match self.kind {
            ReacherKind::Vertical => {
                // The original rejection-samples ‖goal‖ < 2, which always passes for U(−.2, .2)².
                let goal = [uniform(rng, -0.2, 0.2), uniform(rng, -0.2, 0.2)];
                [goal[0], 0.0, goal[1] + 0.25]
            }
            ReacherKind::Turn => {
                let angle = uniform(rng, -PI, PI);
                [0.35 + 0.15 * angle.cos(), 0.0, 0.25 + 0.15 * angle.sin()]
            }
            ReacherKind::Push => {
                // Box x and z; its angle keeps the U(−π, π) draw above.
                self.qpos_buf[2] = uniform(rng, -0.2, 0.2);
                self.qpos_buf[3] = uniform(rng, 0.03, 0.05);
                let goal = uniform(rng, -0.2, 0.2);
                [goal, 0.0, 0.03]
            }
        };
        for v in self.qvel_buf.iter_mut() {
            *v = uniform(rng, -0.005, 0.005);
        }
        match self.kind {
            ReacherKind::Vertical => {}
            // The spinner starts at rest.
            ReacherKind::Turn => self.qvel_buf[2] = 0.0,
            // The box starts at rest.
            ReacherKind::Push => self.qvel_buf[2..5].fill(0.0),
        }
        target
    }
}

impl Task for Reacher {
    fn reset_model(&mut self, sim: &mut Sim, rng: &mut ChaCha8Rng) {
        self.last_reset_contact_free = false;
        for tries in 1..=MAX_RESET_TRIES {
            let target = self.draw(rng);
            sim.set_mocap_pos(self.target_mocap, target);
            // `set_state` runs `mj_forward`, which runs collision detection.
            sim.set_state(&self.qpos_buf, &self.qvel_buf)
                .expect("reset buffers are sized from the model");
            self.last_reset_tries = tries;
            if sim.ncon() == 0 {
                self.last_reset_contact_free = true;
                break;
            }
        }
    }

    #[inline]
    fn step(&mut self, sim: &mut Sim, action: &[f32]) -> f32 {
        // Pre-step reward: positions as they stand before the physics step.
        let target = sim.xpos(self.target);
        let ctrl_cost = sum_sq(action);
        let reward = match self.kind {
            ReacherKind::Vertical => -dist3(sim.xpos(self.fingertip), target) - ctrl_cost,
            ReacherKind::Turn => {
                let tip = sim.site_xpos(self.tip_site.expect("turn has a tip site"));
                -10.0 * dist3(tip, target) - 0.5 * ctrl_cost
            }
            ReacherKind::Push => {
                let box_pos = sim.xpos(self.box_body.expect("push has a box"));
                -10.0 * dist3(box_pos, target)
                    - 0.5 * dist3(sim.xpos(self.fingertip), box_pos)
                    - ctrl_cost
            }
        };
        sim.set_ctrl(action);
        sim.simulate();
        reward as f32
    }

    #[inline]
    fn observe(&self, sim: &Sim, obs: &mut [f32]) {
        let qpos = sim.qpos();
        let qvel = sim.qvel();
        let target = sim.mocap_pos(self.target_mocap);
        obs[0] = qpos[0].cos() as f32;
        obs[1] = qpos[1].cos() as f32;
        obs[2] = qpos[0].sin() as f32;
        obs[3] = qpos[1].sin() as f32;
        match self.kind {
            ReacherKind::Vertical => {
                // [cos q (2), sin q (2), target x z (2), qvel (2), tip − target (3)]
                obs[4] = target[0] as f32;
                obs[5] = target[2] as f32;
                obs[6] = qvel[0] as f32;
                obs[7] = qvel[1] as f32;
                let tip = sim.xpos(self.fingertip);
                let target_xpos = sim.xpos(self.target);
                for i in 0..3 {
                    obs[8 + i] = (tip[i] - target_xpos[i]) as f32;
                }
            }
            ReacherKind::Turn => {
                // [cos q (2), sin q (2), target x z (2), qvel (3), tip site x z (2)]
                obs[4] = target[0] as f32;
                obs[5] = target[2] as f32;
                for i in 0..3 {
                    obs[6 + i] = qvel[i] as f32;
                }
                let tip = sim.site_xpos(self.tip_site.expect("turn has a tip site"));
                obs[9] = tip[0] as f32;
                obs[10] = tip[2] as f32;
            }
            ReacherKind::Push => {
                // [cos q (2), sin q (2), box x z angle (3), target x z (2), qvel (5)]
                for i in 0..3 {
                    obs[4 + i] = qpos[2 + i] as f32;
                }
                obs[7] = target[0] as f32;
                obs[8] = target[2] as f32;
                for i in 0..5 {
                    obs[9 + i] = qvel[i] as f32;
                }
            }
        }
    }
}
