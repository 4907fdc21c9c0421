//! The task table: the nine tasks' names and static sizes, without MuJoCo.
//!
//! Everything the learner needs to know about a task (the sizes it builds its networks from,
//! the action bounds, the time limit) is static, so it lives here, where both sides of the
//! protocol can read it and the learner does not link MuJoCo. The numbers are the facts
//! sheet's (`docs/environments.md`). `actors` builds the runnable envs from this table
//! (its `envs::spec`, `EnvSpec` and `TASK_NAMES` are these) and checks each row against the
//! compiled MJCF model: the actuator count, `ctrlrange` and `timestep` whenever an env is built,
//! the observation size too in `actors/tests/dimensions.rs`.

use serde::{Deserialize, Serialize};

/// Everything a learner needs to know about a task, without building its model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// The CLI name, one of [`TASK_NAMES`].
    pub name: String,
    /// Length of every observation.
    pub obs_dim: usize,
    /// Length of every action (the number of actuators).
    pub act_dim: usize,
    /// Lower action bounds (the actuators' `ctrlrange`), `act_dim` values.
    pub act_low: Vec<f32>,
    /// Upper action bounds (the actuators' `ctrlrange`), `act_dim` values.
    pub act_high: Vec<f32>,
    /// The time limit: the step that reaches it returns `truncated = true`.
    pub max_episode_steps: u32,
    /// MuJoCo's `timestep` in seconds.
    pub timestep: f64,
    /// `mj_step` calls per env step.
    pub frame_skip: u32,
    /// Seconds per env step: `timestep × frame_skip`.
    pub dt: f64,
}

/// A name that is none of [`TASK_NAMES`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown env '{name}': expected one of {}", TASK_NAMES.join(", "))]
pub struct UnknownTask {
    /// The name asked for.
    pub name: String,
}

/// One row of the hand-written table behind [`spec`]. `act_dim` is the length of the bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaticSpec {
    pub name: &'static str,
    pub obs_dim: usize,
    pub act_low: &'static [f32],
    pub act_high: &'static [f32],
    pub max_episode_steps: u32,
    pub timestep: f64,
    pub frame_skip: u32,
}

const UNIT_2: &[f32] = &[1.0, 1.0];
const NEG_UNIT_2: &[f32] = &[-1.0, -1.0];

/// The nine tasks, in the paper's order (three reachers, three arms, three mazes).
pub const STATIC_SPECS: [StaticSpec; 9] = [
    StaticSpec {
        name: "reacher-vertical",
        obs_dim: 11,
        act_low: NEG_UNIT_2,
        act_high: UNIT_2,
        max_episode_steps: 100,
        timestep: 0.01,
        frame_skip: 2,
    },
    StaticSpec {
        name: "reacher-turn",
        obs_dim: 11,
        act_low: NEG_UNIT_2,
        act_high: UNIT_2,
        max_episode_steps: 100,
        timestep: 0.01,
        frame_skip: 2,
    },
    StaticSpec {
        name: "reacher-push",
        obs_dim: 14,
        act_low: NEG_UNIT_2,
        act_high: UNIT_2,
        max_episode_steps: 100,
        timestep: 0.01,
        frame_skip: 2,
    },
    StaticSpec {
        name: "pusher",
        obs_dim: 23,
        act_low: &[-2.0; 7],
        act_high: &[2.0; 7],
        max_episode_steps: 100,
        timestep: 0.01,
        frame_skip: 5,
    },
    StaticSpec {
        name: "striker",
        obs_dim: 23,
        act_low: &[-3.0; 7],
        act_high: &[3.0; 7],
        max_episode_steps: 100,
        timestep: 0.01,
        frame_skip: 5,
    },
    StaticSpec {
        name: "thrower",
        obs_dim: 23,
        act_low: &[-10.0, -10.0, -10.0, -10.0, -15.0, -15.0, -15.0],
        act_high: &[10.0, 10.0, 10.0, 10.0, 15.0, 15.0, 15.0],
        max_episode_steps: 100,
        timestep: 0.01,
        frame_skip: 5,
    },
    StaticSpec {
        name: "maze-medium",
        obs_dim: 4,
        act_low: NEG_UNIT_2,
        act_high: UNIT_2,
        max_episode_steps: 600,
        timestep: 0.01,
        frame_skip: 1,
    },
    StaticSpec {
        name: "maze-large",
        obs_dim: 4,
        act_low: NEG_UNIT_2,
        act_high: UNIT_2,
        max_episode_steps: 800,
        timestep: 0.01,
        frame_skip: 1,
    },
    StaticSpec {
        name: "maze-ultra",
        obs_dim: 4,
        act_low: NEG_UNIT_2,
        act_high: UNIT_2,
        max_episode_steps: 1000,
        timestep: 0.01,
        frame_skip: 1,
    },
];

/// The CLI names of the nine tasks, in the paper's order (the names of [`STATIC_SPECS`]).
pub const TASK_NAMES: [&str; 9] = {
    let mut names = [""; 9];
    let mut i = 0;
    while i < names.len() {
        names[i] = STATIC_SPECS[i].name;
        i += 1;
    }
    names
};

impl StaticSpec {
    /// The row of the task called `name`.
    pub fn find(name: &str) -> Result<&'static StaticSpec, UnknownTask> {
        STATIC_SPECS
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| UnknownTask {
                name: name.to_string(),
            })
    }

    /// Length of every action.
    pub fn act_dim(&self) -> usize {
        self.act_low.len()
    }

    /// The owned [`EnvSpec`] of this row.
    pub fn to_spec(&self) -> EnvSpec {
        EnvSpec {
            name: self.name.to_string(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim(),
            act_low: self.act_low.to_vec(),
            act_high: self.act_high.to_vec(),
            max_episode_steps: self.max_episode_steps,
            timestep: self.timestep,
            frame_skip: self.frame_skip,
            dt: self.timestep * self.frame_skip as f64,
        }
    }
}

/// The spec of the task called `name`; the error names it and lists the valid ones.
///
/// ```
/// let spec = protocol::tasks::spec("pusher").unwrap();
/// assert_eq!((spec.obs_dim, spec.act_dim), (23, 7));
/// let err = protocol::tasks::spec("pushr").unwrap_err();
/// assert!(err.to_string().starts_with("unknown env 'pushr': expected one of reacher-vertical, "));
/// ```
pub fn spec(name: &str) -> Result<EnvSpec, UnknownTask> {
    StaticSpec::find(name).map(StaticSpec::to_spec)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_every_row_is_consistent() {
        for (i, s) in STATIC_SPECS.iter().enumerate() {
            assert_eq!(TASK_NAMES[i], s.name);
            assert!(!TASK_NAMES[..i].contains(&s.name), "{} twice", s.name);
            assert_eq!(s.act_low.len(), s.act_high.len(), "{}", s.name);
            assert!(
                s.act_low.iter().zip(s.act_high).all(|(l, h)| l < h),
                "{}",
                s.name
            );
            assert!(
                s.obs_dim > 0 && s.max_episode_steps > 0 && s.frame_skip > 0,
                "{}",
                s.name
            );
            let spec = spec(s.name).unwrap();
            assert_eq!(spec.act_dim, s.act_low.len());
            assert_eq!(spec.dt, s.timestep * s.frame_skip as f64);
        }
    }

    #[test]
    fn an_unknown_name_is_named_with_the_valid_ones() {
        let err = spec("thrown").unwrap_err();
        assert_eq!(
            err,
            UnknownTask {
                name: "thrown".into()
            }
        );
        assert_eq!(
            err.to_string(),
            "unknown env 'thrown': expected one of reacher-vertical, reacher-turn, reacher-push, \
             pusher, striker, thrower, maze-medium, maze-large, maze-ultra"
        );
    }
}
