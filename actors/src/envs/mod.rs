//! The nine MuJoCo tasks of the paper behind one small gymnasium-style interface.
//!
//! Three families, written for this project from the facts sheet
//! (`docs/environments.md`) with our own MJCF files in `actors/models/`:
//! - [`reacher`]: the DynE 2-DoF arms in a vertical plane (`reacher-vertical`, `reacher-turn`,
//!   `reacher-push`); RK4, dt 0.01 × 2, 100 steps.
//! - [`arm`]: the gym-v2 7-DoF arms (`pusher`, `striker`, `thrower`); Euler, dt 0.01 × 5,
//!   100 steps.
//! - [`maze`]: the D4RL maze2d point mass (`maze-medium`, `maze-large`, `maze-ultra`); the models
//!   are generated from the layout strings; Euler, dt 0.01, 600/800/1000 steps.
//!
//! # The interface
//! - [`spec`] gives a task's [`EnvSpec`] without touching MuJoCo: the static sizes live in
//!   [`protocol::tasks`] (re-exported here as [`EnvSpec`] and [`TASK_NAMES`]), where the learner
//!   reads them without linking this crate; [`make`] builds a runnable [`Env`], checking its
//!   compiled model against that table.
//!   [`make_many`] builds `n` of them on one compiled `MjModel` (each its own `MjData` and RNG),
//!   as an actor does: one copy of the model in the cache instead of `n`.
//! - [`Env::reset`]`(seed)` returns the first observation. `Some(seed)` reseeds the env's own RNG
//!   (ChaCha8, `seed_from_u64`); `None` continues the current stream, as in gymnasium.
//! - [`Env::step`]`(action)` returns a [`Step`] (`obs`, `reward`, `terminated`, `truncated`).
//!   Observations are `f32` copies of MuJoCo's `f64` state; nothing is allocated per step.
//!
//! # Deviations and decisions
//! - **Reward timing as in the originals.** The arms compute the reward from the state *before*
//!   the physics step (with the current action in the control cost), the mazes after it.
//! - **Positions are read the way the originals read them.** mujoco-py and our code both read
//!   `data.xpos` / `data.site_xpos` as the last `mj_step` left them. Those are the kinematics
//!   `mj_step` computed on its way, not of the `qpos` it returns: with Euler, of the state at the
//!   start of the last substep; with RK4, of its last intermediate stage. The originals' rewards
//!   and observations carry the same lag (`qpos`/`qvel` parts are current), so we keep it rather
//!   than pay for an extra `mj_kinematics` per step. Right after a reset everything is current.
//! - **Latches (Striker, Thrower).** The originals keep a live numpy view of `xpos`, so their
//!   "strike position" and "hit location" are never latched. We implement the evident intent and
//!   copy the position at the moment of the strike or hit. [`arm::ArmEnv::with_live_view_latch`]
//!   reproduces the original (unlatched) behaviour.
//! - **The reachers' target** is a mocap body instead of a static body moved by editing
//!   `model.body_pos`: it has no mass, no joint and no collision, so physics and observations
//!   are the same, and the compiled model stays immutable (shareable across envs).
//! - **Contact rejection** at reset uses MuJoCo's own collision detection: after setting the
//!   sampled state, `mj_forward` runs and the try is accepted when `ncon == 0`, up to 1000 tries
//!   (the last try is kept if none passes, as the original loop does).
//! - **Time limits are truncation.** No task ever sets `terminated`; `truncated` is set on the
//!   step that reaches `max_episode_steps`. Stepping again before `reset` is an error.
//! - **Actions.** NaN, infinite or wrong-length actions are rejected with [`EnvError`]. Finite
//!   out-of-range actions are accepted as in gym: MuJoCo clamps `ctrl` to `ctrlrange`, while the
//!   arms' control cost uses the raw action; the mazes clip to [−1, 1] first, as D4RL does.
//! - **RNG streams.** Draws follow the originals' structure (same distributions, same order
//!   within a reset) but come from ChaCha8, so no trajectory matches numpy's draws. An env that
//!   was never reset with a seed uses seed 0, so every run is reproducible.
//! - **The maze's velocity clip** writes `qvel` directly; the original goes through
//!   `set_state`, whose extra `mj_forward` is recomputed by `mj_step` anyway. This and the mocap
//!   target are checked bit for bit against the originals' paths in `tests/fidelity.rs`.
//! - **Small omissions.** ReacherPush's `box_pos` draw, which the original never uses, is not
//!   made; visual-only elements (lights, materials, the maze's target marker) are left out.
//! - **MuJoCo version.** The originals ran on MuJoCo 1.5/2.0; we run 3.17 with its default solver
//!   settings, as the facts sheet's verified values were read from a modern MuJoCo. The reset
//!   statistics match the sheet (ReacherVertical about 1.2 tries, ReacherPush about 16 tries,
//!   accepted box tilt up to 0.29 rad; `tests/resets.rs` prints them).

pub mod arm;
pub mod maze;
pub mod reacher;

use std::sync::Arc;

use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub use protocol::tasks::{EnvSpec, TASK_NAMES};
use protocol::tasks::{StaticSpec, UnknownTask};

/// What can go wrong when naming, building or stepping an env.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The name is none of [`TASK_NAMES`] (the message names it and lists them).
    #[error(transparent)]
    UnknownEnv(#[from] UnknownTask),
    /// The action does not have `act_dim` values.
    #[error("action for {env} has {found} values: expected {expected}")]
    ActionLength {
        env: &'static str,
        expected: usize,
        found: usize,
    },
    /// The action holds a NaN or an infinity.
    #[error("action for {env} has {value} at index {index}: expected finite values")]
    NonFiniteAction {
        env: &'static str,
        index: usize,
        value: f32,
    },
    /// `step` before the first `reset`.
    #[error("step called on {env} before reset: call reset first")]
    StepBeforeReset { env: &'static str },
    /// `step` after the episode was truncated.
    #[error("step called on {env} after its episode ended at {steps} steps: call reset first")]
    EpisodeOver { env: &'static str, steps: u32 },
    /// MuJoCo rejected a model.
    #[error("could not compile the MuJoCo model of {env}: {source}")]
    Model {
        env: &'static str,
        #[source]
        source: mujoco_rs::prelude::MjModelError,
    },
    /// A compiled model lacks a body or site the env reads, or has other sizes than its spec.
    #[error("the MuJoCo model of {env} does not match its spec: {detail}")]
    ModelMismatch { env: &'static str, detail: String },
    /// A maze layout string is malformed.
    #[error("maze layout of {maze} is malformed: {detail}")]
    MazeLayout { maze: &'static str, detail: String },
    /// `set_state` got vectors of the wrong length.
    #[error(
        "set_state on {env} got {found_qpos} qpos and {found_qvel} qvel values: expected {nq} and {nv}"
    )]
    StateLength {
        env: &'static str,
        nq: usize,
        nv: usize,
        found_qpos: usize,
        found_qvel: usize,
    },
}

/// One transition, borrowing the env's observation buffer (no allocation per step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step<'a> {
    /// The observation after the step, `obs_dim` values.
    pub obs: &'a [f32],
    /// The reward of this step, computed where the original computes it.
    pub reward: f32,
    /// Reached a terminal state. None of the nine tasks ever terminates.
    pub terminated: bool,
    /// Cut off by the time limit (`max_episode_steps`).
    pub truncated: bool,
}

/// A task in gymnasium's terms. Implementations keep MuJoCo's `f64` state inside and hand out
/// `f32` observations.
pub trait Env: Send {
    /// The task's spec (the same value [`spec`] returns for its name).
    fn spec(&self) -> &EnvSpec;
    /// Starts a new episode and returns its first observation. `Some(seed)` reseeds the env's
    /// RNG; `None` continues it.
    fn reset(&mut self, seed: Option<u64>) -> &[f32];
    /// Applies `action` for one env step (`frame_skip` physics steps).
    fn step(&mut self, action: &[f32]) -> Result<Step<'_>, EnvError>;
    /// The current observation (the last one `reset` or `step` returned).
    fn obs(&self) -> &[f32];
    /// Env steps taken in the current episode.
    fn elapsed_steps(&self) -> u32;
    /// The simulation inside, read-only (diagnostics, and the benchmark's raw baseline, which
    /// steps a copy of this very compiled model).
    fn sim(&self) -> &Sim;
}

/// The spec of the task called `name`: [`protocol::tasks::spec`] with this module's error.
/// Cheap: it does not load MuJoCo.
pub fn spec(name: &str) -> Result<EnvSpec, EnvError> {
    Ok(protocol::tasks::spec(name)?)
}

/// Builds the task called `name`: compiles its model and returns it ready for `reset`.
pub fn make(name: &str) -> Result<Box<dyn Env>, EnvError> {
    Ok(match Family::of(name)? {
        Family::Reacher(kind) => Box::new(reacher::ReacherEnv::new(kind)?),
        Family::Arm(kind) => Box::new(arm::ArmEnv::new(kind)?),
        Family::Maze(kind) => Box::new(maze::MazeEnv::new(kind)?),
    })
}

/// Builds `n` envs of the task called `name` on one compiled model: each has its own `MjData`
/// and RNG, and all read the same immutable `MjModel` (compiled once; one copy in the cache
/// instead of `n`). Each env behaves exactly as one from [`make`].
pub fn make_many(name: &str, n: usize) -> Result<Vec<Box<dyn Env>>, EnvError> {
    let family = Family::of(name)?;
    let model = Arc::new(compile_model(name)?);
    (0..n)
        .map(|_| -> Result<Box<dyn Env>, EnvError> {
            let model = Arc::clone(&model);
            Ok(match family {
                Family::Reacher(kind) => Box::new(reacher::ReacherEnv::with_model(kind, model)?),
                Family::Arm(kind) => Box::new(arm::ArmEnv::with_model(kind, model)?),
                Family::Maze(kind) => Box::new(maze::MazeEnv::with_model(kind, model)?),
            })
        })
        .collect()
}

/// Compiles the MuJoCo model the task called `name` steps, the very one [`make`] uses (for the
/// raw `mj_step` baseline of the benchmark, and for tests that read the model).
pub fn compile_model(name: &str) -> Result<MjModel, EnvError> {
    let env = Family::of(name)?.name();
    MjModel::from_xml_string(&model_xml(name)?).map_err(|source| EnvError::Model { env, source })
}

/// The MJCF text of the task called `name`, what [`compile_model`] compiles (self-contained:
/// no file it refers to), e.g. for `python -m acr_actor render` to draw a recorded episode.
pub fn model_xml(name: &str) -> Result<String, EnvError> {
    Ok(match Family::of(name)? {
        Family::Reacher(kind) => kind.xml().to_string(),
        Family::Arm(kind) => kind.xml().to_string(),
        Family::Maze(kind) => maze::maze_xml(&kind.layout()?),
    })
}

/// Which family and variant a name stands for: the env type [`make`] builds. The static sizes
/// are [`protocol::tasks`]'s table, looked up by the same name.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Family {
    Reacher(reacher::ReacherKind),
    Arm(arm::ArmKind),
    Maze(maze::MazeKind),
}

impl Family {
    /// Every variant, in [`TASK_NAMES`]' order.
    const ALL: [Family; 9] = [
        Family::Reacher(reacher::ReacherKind::Vertical),
        Family::Reacher(reacher::ReacherKind::Turn),
        Family::Reacher(reacher::ReacherKind::Push),
        Family::Arm(arm::ArmKind::Pusher),
        Family::Arm(arm::ArmKind::Striker),
        Family::Arm(arm::ArmKind::Thrower),
        Family::Maze(maze::MazeKind::Medium),
        Family::Maze(maze::MazeKind::Large),
        Family::Maze(maze::MazeKind::Ultra),
    ];

    /// The variant called `name`, one of [`TASK_NAMES`].
    fn of(name: &str) -> Result<Family, UnknownTask> {
        Family::ALL
            .into_iter()
            .find(|f| f.name() == name)
            .ok_or_else(|| UnknownTask {
                name: name.to_string(),
            })
    }

    fn name(self) -> &'static str {
        match self {
            Family::Reacher(kind) => kind.name(),
            Family::Arm(kind) => kind.name(),
            Family::Maze(kind) => kind.name(),
        }
    }
}

/// The simulation an env wraps: the compiled model and its `MjData`, with the few accessors the
/// tasks use. Positions are read as the last `mj_step` left them (see the module docs).
pub struct Sim {
    data: MjData<Arc<MjModel>>,
    env: &'static str,
    frame_skip: u32,
}

impl Sim {
    fn new(env: &'static str, model: Arc<MjModel>, frame_skip: u32) -> Self {
        Sim {
            data: MjData::new(model),
            env,
            frame_skip,
        }
    }

    /// The compiled model.
    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// The raw `MjData`, for reading anything the accessors below do not cover.
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// The positions of the model's mocap bodies (the reachers' targets), flattened.
    pub fn mocap_pos_flat(&self) -> Vec<f64> {
        self.data.mocap_pos().iter().flatten().copied().collect()
    }

    /// Simulated seconds per env step: `timestep × frame_skip`.
    pub fn step_seconds(&self) -> f64 {
        self.model().ffi().opt.timestep * self.frame_skip as f64
    }

    /// The model's default pose (gym's `init_qpos`).
    pub fn model_qpos0(&self) -> &[f64] {
        self.model().qpos0()
    }

    /// World position of a body frame's origin (what gym's `get_body_com` returns).
    #[inline]
    pub fn xpos(&self, body_id: usize) -> [f64; 3] {
        self.data.xpos()[body_id]
    }

    /// World position of a site.
    #[inline]
    pub fn site_xpos(&self, site_id: usize) -> [f64; 3] {
        self.data.site_xpos()[site_id]
    }

    /// Number of contacts found by the last collision pass (`mj_forward` or `mj_step`).
    pub fn ncon(&self) -> usize {
        self.data.ffi().ncon as usize
    }

    /// Sets `qpos` and `qvel`, then runs `mj_forward` (gym's `set_state`).
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        let (nq, nv) = (self.data.qpos().len(), self.data.qvel().len());
        if qpos.len() != nq || qvel.len() != nv {
            return Err(EnvError::StateLength {
                env: self.env,
                nq,
                nv,
                found_qpos: qpos.len(),
                found_qvel: qvel.len(),
            });
        }
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        Ok(())
    }

    /// `mj_resetData`: qpos ← qpos0, qvel ← 0, mocap bodies at their model positions.
    fn reset_data(&mut self) {
        self.data.reset();
    }

    /// Writes an (already validated) action into `ctrl`; MuJoCo clamps it to `ctrlrange`.
    #[inline]
    fn set_ctrl(&mut self, action: &[f32]) {
        for (ctrl, &a) in self.data.ctrl_mut().iter_mut().zip(action) {
            *ctrl = a as f64;
        }
    }

    /// gym's `do_simulation` after `ctrl` is set: `frame_skip` × `mj_step`.
    #[inline]
    fn simulate(&mut self) {
        for _ in 0..self.frame_skip {
            self.data.step();
        }
    }

    fn body_id(&self, name: &str) -> Result<usize, EnvError> {
        self.model()
            .name_to_id(MjtObjBase::mjOBJ_BODY, name)
            .ok_or_else(|| EnvError::ModelMismatch {
                env: self.env,
                detail: format!("no body named '{name}'"),
            })
    }

    fn site_id(&self, name: &str) -> Result<usize, EnvError> {
        self.model()
            .name_to_id(MjtObjBase::mjOBJ_SITE, name)
            .ok_or_else(|| EnvError::ModelMismatch {
                env: self.env,
                detail: format!("no site named '{name}'"),
            })
    }

    /// The mocap slot of a mocap body.
    fn mocap_id(&self, body_id: usize) -> Result<usize, EnvError> {
        let mocap = self.model().body_mocapid()[body_id];
        usize::try_from(mocap).map_err(|_| EnvError::ModelMismatch {
            env: self.env,
            detail: format!("body {body_id} is not a mocap body"),
        })
    }

    fn mocap_pos(&self, mocap_id: usize) -> [f64; 3] {
        self.data.mocap_pos()[mocap_id]
    }

    fn set_mocap_pos(&mut self, mocap_id: usize, pos: [f64; 3]) {
        self.data.mocap_pos_mut()[mocap_id] = pos;
    }

    /// Checks the compiled model against the hand-written spec, so that a wrong MJCF fails at
    /// construction instead of producing wrong-sized observations.
    fn check_against(&self, spec: &StaticSpec, nq: usize, nv: usize) -> Result<(), EnvError> {
        let model = self.model().ffi();
        let mismatch = |detail: String| EnvError::ModelMismatch {
            env: spec.name,
            detail,
        };
        if model.nq as usize != nq || model.nv as usize != nv {
            return Err(mismatch(format!(
                "nq {} and nv {}: expected {nq} and {nv}",
                model.nq, model.nv
            )));
        }
        if model.nu as usize != spec.act_low.len() {
            return Err(mismatch(format!(
                "{} actuators: expected {}",
                model.nu,
                spec.act_low.len()
            )));
        }
        if model.opt.timestep != spec.timestep {
            return Err(mismatch(format!(
                "timestep {}: expected {}",
                model.opt.timestep, spec.timestep
            )));
        }
        for (i, range) in self.model().actuator_ctrlrange().iter().enumerate() {
            if range[0] as f32 != spec.act_low[i] || range[1] as f32 != spec.act_high[i] {
                return Err(mismatch(format!(
                    "actuator {i} ctrlrange [{}, {}]: expected [{}, {}]",
                    range[0], range[1], spec.act_low[i], spec.act_high[i]
                )));
            }
        }
        Ok(())
    }
}

/// One family's physics-facing half: how it resets, steps and observes. [`MujocoEnv`] adds the
/// parts every task shares (validation, RNG, time limit, observation buffer).
pub trait Task: Send + 'static {
    /// gym's `reset_model`: samples the initial state from `rng`, with `sim` freshly
    /// `mj_resetData`-ed, and leaves it forwarded.
    fn reset_model(&mut self, sim: &mut Sim, rng: &mut ChaCha8Rng);
    /// One env step with a validated action: the reward is computed where the original computes
    /// it, around `frame_skip` physics steps.
    fn step(&mut self, sim: &mut Sim, action: &[f32]) -> f32;
    /// Writes the observation (`obs_dim` values) of the current state.
    fn observe(&self, sim: &Sim, obs: &mut [f32]);
}

/// A task plus what all tasks share. [`reacher::ReacherEnv`], [`arm::ArmEnv`] and
/// [`maze::MazeEnv`] are this type with their task.
pub struct MujocoEnv<T: Task> {
    spec: EnvSpec,
    name: &'static str,
    sim: Sim,
    task: T,
    rng: ChaCha8Rng,
    obs: Vec<f32>,
    elapsed_steps: u32,
    /// No step is allowed before the first reset, nor after truncation.
    episode_open: bool,
    has_been_reset: bool,
}

/// The seed an env's RNG starts from until `reset(Some(seed))`.
pub const DEFAULT_SEED: u64 = 0;

impl<T: Task> MujocoEnv<T> {
    fn build(
        static_spec: &'static StaticSpec,
        model: Arc<MjModel>,
        nq: usize,
        nv: usize,
        make_task: impl FnOnce(&Sim) -> Result<T, EnvError>,
    ) -> Result<Self, EnvError> {
        let sim = Sim::new(static_spec.name, model, static_spec.frame_skip);
        sim.check_against(static_spec, nq, nv)?;
        let task = make_task(&sim)?;
        Ok(MujocoEnv {
            spec: static_spec.to_spec(),
            name: static_spec.name,
            sim,
            task,
            rng: ChaCha8Rng::seed_from_u64(DEFAULT_SEED),
            obs: vec![0.0; static_spec.obs_dim],
            elapsed_steps: 0,
            episode_open: false,
            has_been_reset: false,
        })
    }

    /// The simulation, for reading state (tests, diagnostics).
    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    /// The task, for reading its episode state (latches, targets).
    pub fn task(&self) -> &T {
        &self.task
    }

    /// gym's `set_state`: overwrites `qpos` and `qvel` mid-episode (then `mj_forward`) and
    /// refreshes the observation. Used by tests to place the system in hand-chosen states.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<&[f32], EnvError> {
        self.sim.set_state(qpos, qvel)?;
        self.task.observe(&self.sim, &mut self.obs);
        Ok(&self.obs)
    }

    fn validate(&self, action: &[f32]) -> Result<(), EnvError> {
        if !self.episode_open {
            return Err(if self.has_been_reset {
                EnvError::EpisodeOver {
                    env: self.name,
                    steps: self.elapsed_steps,
                }
            } else {
                EnvError::StepBeforeReset { env: self.name }
            });
        }
        if action.len() != self.spec.act_dim {
            return Err(EnvError::ActionLength {
                env: self.name,
                expected: self.spec.act_dim,
                found: action.len(),
            });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction {
                env: self.name,
                index,
                value,
            });
        }
        Ok(())
    }
}

impl<T: Task> Env for MujocoEnv<T> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>) -> &[f32] {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.sim.reset_data();
        self.task.reset_model(&mut self.sim, &mut self.rng);
        self.task.observe(&self.sim, &mut self.obs);
        self.elapsed_steps = 0;
        self.episode_open = true;
        self.has_been_reset = true;
        &self.obs
    }

    fn step(&mut self, action: &[f32]) -> Result<Step<'_>, EnvError> {
        self.validate(action)?;
        let reward = self.task.step(&mut self.sim, action);
        self.task.observe(&self.sim, &mut self.obs);
        self.elapsed_steps += 1;
        let truncated = self.elapsed_steps >= self.spec.max_episode_steps;
        if truncated {
            self.episode_open = false;
        }
        Ok(Step {
            obs: &self.obs,
            reward,
            terminated: false,
            truncated,
        })
    }

    fn obs(&self) -> &[f32] {
        &self.obs
    }

    fn elapsed_steps(&self) -> u32 {
        self.elapsed_steps
    }

    fn sim(&self) -> &Sim {
        &self.sim
    }
}

/// One draw of U(low, high), as numpy's `uniform(low, high)`: `low + (high − low)·u`, u ∈ [0, 1).
#[inline]
pub(crate) fn uniform(rng: &mut ChaCha8Rng, low: f64, high: f64) -> f64 {
    low + (high - low) * rng.random::<f64>()
}

/// One draw of N(0, 1) by the Box–Muller transform (the shared one in `protocol::draws`; exact
/// enough for a reset noise and fully deterministic).
pub(crate) use protocol::draws::standard_normal;

/// Euclidean norm of the difference of two 3-vectors.
#[inline]
pub(crate) fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Σ a², accumulated in `f64`.
#[inline]
pub(crate) fn sum_sq(action: &[f32]) -> f64 {
    action.iter().map(|&a| (a as f64) * (a as f64)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_of_the_table_has_its_family_and_no_other() {
        let names: Vec<&str> = Family::ALL.iter().map(|f| f.name()).collect();
        assert_eq!(names, TASK_NAMES.to_vec());
        for name in TASK_NAMES {
            assert_eq!(Family::of(name).unwrap().name(), name);
        }
        assert!(Family::of("thrown").is_err());
    }
}
