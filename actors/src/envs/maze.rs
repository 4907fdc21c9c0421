//! The D4RL maze2d family: a point mass (sphere r 0.1, gear-100 motors on x and y slides) in a
//! maze of unit wall boxes, no gravity, Euler, dt 0.01. Facts sheet sections 7–9.
//!
//! The models are generated from the layout strings, as D4RL's `point_maze(maze_str)` does: rows
//! are separated by `\`, `#` is a wall, `O`, ` ` and `0` are empty, `G` is the goal. Row index
//! `w` maps to world x and column `h` to world y; a wall at `(w, h)` is a box at
//! `(w + 1, h + 1, 0)`, while the particle's body sits at (1.2, 1.2, 0), so `qpos = (r, c)` is
//! 0.2 off the centre of cell `(r, c)` (D4RL's offset, kept). Observations, target and resets are
//! in qpos coordinates.
//!
//! Step (as D4RL's `MazeEnv.step`): clip the action to [−1, 1]; clip `qvel` to [−5, 5]; one
//! `mj_step`; observe `[qpos_x, qpos_y, qvel_x, qvel_y]`; reward, *after* the step, sparse:
//! `1 if ‖qpos − goal‖ ≤ 0.5 else 0`. Never terminates, not even at the goal.
//!
//! Reset: a cell drawn uniformly from the empty cells (sorted) plus the goal cell,
//! `qpos = cell + U(−0.1, 0.1)²`, `qvel = N(0, 0.1²)²`. The target stays at the goal cell.

use std::fmt::Write as _;
use std::sync::Arc;

use mujoco_rs::prelude::MjModel;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{EnvError, MujocoEnv, Sim, StaticSpec, Task, standard_normal, uniform};

/// `maze2d-medium-v1` (8×8), goal at (6, 6).
pub const MEDIUM_MAZE: &str = concat!(
    "########\\",
    "#OO##OO#\\",
    "#OO#OOO#\\",
    "##OOO###\\",
    "#OO#OOO#\\",
    "#O#OO#O#\\",
    "#OOO#OG#\\",
    "########",
);

/// `maze2d-large-v1` (9×12), goal at (7, 9).
pub const LARGE_MAZE: &str = concat!(
    "############\\",
    "#OOOO#OOOOO#\\",
    "#O##O#O#O#O#\\",
    "#OOOOOO#OOO#\\",
    "#O####O###O#\\",
    "#OO#O#OOOOO#\\",
    "##O#O#O#O###\\",
    "#OO#OOO#OGO#\\",
    "############",
);

/// `maze2d-ultra-v1` (12×16, the TAP antmaze-ultra layout), goal at (10, 14).
pub const ULTRA_MAZE: &str = concat!(
    "################\\",
    "#OOOOOOO#OOOOOO#\\",
    "#O###O#O#O##O#O#\\",
    "#O###O#OOOO#O#O#\\",
    "#OOO#O##O###O#O#\\",
    "#O#OOO#OOOOOOOO#\\",
    "#OOO#OOO#O###O##\\",
    "#O#O###O#OOO#O##\\",
    "#OOOOOOO#O#OOOO#\\",
    "##O##O#OOO####O#\\",
    "##O#OO#O#OOOOOG#\\",
    "################",
);

/// Which of the three mazes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MazeKind {
    Medium,
    Large,
    Ultra,
}

impl MazeKind {
    pub fn name(self) -> &'static str {
        match self {
            MazeKind::Medium => "maze-medium",
            MazeKind::Large => "maze-large",
            MazeKind::Ultra => "maze-ultra",
        }
    }

    pub fn layout_str(self) -> &'static str {
        match self {
            MazeKind::Medium => MEDIUM_MAZE,
            MazeKind::Large => LARGE_MAZE,
            MazeKind::Ultra => ULTRA_MAZE,
        }
    }

    pub fn layout(self) -> Result<MazeLayout, EnvError> {
        MazeLayout::parse(self.name(), self.layout_str())
    }
}

/// A parsed layout.
#[derive(Debug, Clone, PartialEq)]
pub struct MazeLayout {
    pub rows: usize,
    pub cols: usize,
    /// Wall cells `(row, col)`, row-major.
    pub walls: Vec<(usize, usize)>,
    /// D4RL's `empty_and_goal_locations`: the empty cells sorted, then the goal cell.
    pub reset_cells: Vec<(usize, usize)>,
    /// The goal cell `(row, col)`, which is also the target in qpos coordinates.
    pub goal: (usize, usize),
}

impl MazeLayout {
    /// Parses a D4RL layout string (rows separated by `\`).
    pub fn parse(maze: &'static str, layout: &str) -> Result<Self, EnvError> {
        let bad = |detail: String| EnvError::MazeLayout { maze, detail };
        let lines: Vec<&str> = layout.trim().split('\\').collect();
        let cols = lines[0].chars().count();
        let mut walls = Vec::new();
        let mut empty = Vec::new();
        let mut goals = Vec::new();
        for (w, line) in lines.iter().enumerate() {
            if line.chars().count() != cols {
                return Err(bad(format!(
                    "row {w} has {} cells: expected {cols} like row 0",
                    line.chars().count()
                )));
            }
            for (h, tile) in line.chars().enumerate() {
                match tile {
                    '#' => walls.push((w, h)),
                    'O' | ' ' | '0' => empty.push((w, h)),
                    'G' => goals.push((w, h)),
                    other => {
                        return Err(bad(format!(
                            "cell ({w}, {h}) is '{other}': expected one of '#', 'O', ' ', '0', 'G'"
                        )));
                    }
                }
            }
        }
        if goals.len() != 1 {
            return Err(bad(format!(
                "{} goal cells 'G': expected exactly 1",
                goals.len()
            )));
        }
        empty.sort();
        let goal = goals[0];
        let mut reset_cells = empty;
        reset_cells.push(goal);
        Ok(MazeLayout {
            rows: lines.len(),
            cols,
            walls,
            reset_cells,
            goal,
        })
    }
}

/// Generates the MJCF of a maze, as D4RL's `point_maze(maze_str)` builds it.
pub fn maze_xml(layout: &MazeLayout) -> String {
    let mut xml = String::from(
        r#"<mujoco model="point_maze">
  <compiler inertiafromgeom="true" angle="radian"/>
  <option timestep="0.01" gravity="0 0 0" iterations="20" integrator="Euler"/>
  <default>
    <joint damping="1" limited="false"/>
    <geom friction=".5 .1 .1" density="1000" margin="0.002" condim="1" contype="2" conaffinity="1"/>
  </default>
  <worldbody>
    <geom name="ground" type="plane" pos="0 0 -0.1" size="40 40 0.25" contype="1" conaffinity="0"/>
    <body name="particle" pos="1.2 1.2 0">
      <geom name="particle_geom" type="sphere" size="0.1" contype="1"/>
      <joint name="ball_x" type="slide" pos="0 0 0" axis="1 0 0"/>
      <joint name="ball_y" type="slide" pos="0 0 0" axis="0 1 0"/>
    </body>
"#,
    );
    for &(w, h) in &layout.walls {
        // Walls keep the default contype 2, so they collide with the particle but not each other.
        writeln!(
            xml,
            r#"    <geom name="wall_{w}_{h}" type="box" pos="{} {} 0" size="0.5 0.5 0.2" conaffinity="1"/>"#,
            w as f64 + 1.0,
            h as f64 + 1.0
        )
        .expect("writing to a String cannot fail");
    }
    xml.push_str(
        r#"  </worldbody>
  <actuator>
    <motor joint="ball_x" ctrllimited="true" ctrlrange="-1 1" gear="100"/>
    <motor joint="ball_y" ctrllimited="true" ctrlrange="-1 1" gear="100"/>
  </actuator>
</mujoco>
"#,
    );
    xml
}

/// The maze task state.
pub struct Maze {
    layout: MazeLayout,
    /// The goal in qpos coordinates.
    target: [f64; 2],
    qpos_buf: [f64; 2],
    qvel_buf: [f64; 2],
    clipped_action: [f32; 2],
}

/// A maze env: [`MujocoEnv`] with the [`Maze`] task.
pub type MazeEnv = MujocoEnv<Maze>;

/// Distance to the goal (in qpos coordinates) within which the sparse reward is 1.
pub const GOAL_RADIUS: f64 = 0.5;
/// D4RL's velocity clip, applied to `qvel` before each step.
pub const MAX_SPEED: f64 = 5.0;

impl MazeEnv {
    /// Generates and compiles the model of `kind` and builds the env.
    pub fn new(kind: MazeKind) -> Result<Self, EnvError> {
        let layout = kind.layout()?;
        let model =
            MjModel::from_xml_string(&maze_xml(&layout)).map_err(|source| EnvError::Model {
                env: kind.name(),
                source,
            })?;
        Self::with_model(kind, Arc::new(model))
    }

    /// Builds the env on `model`, generated and compiled from `kind`'s layout (shared with
    /// other envs).
    pub fn with_model(kind: MazeKind, model: Arc<MjModel>) -> Result<Self, EnvError> {
        let static_spec = StaticSpec::find(kind.name())?;
        let layout = kind.layout()?;
        MujocoEnv::build(static_spec, model, 2, 2, |_sim| {
            let target = [layout.goal.0 as f64, layout.goal.1 as f64];
            Ok(Maze {
                layout,
                target,
                qpos_buf: [0.0; 2],
                qvel_buf: [0.0; 2],
                clipped_action: [0.0; 2],
            })
        })
    }
}

impl Maze {
    pub fn layout(&self) -> &MazeLayout {
        &self.layout
    }

    /// The goal in qpos coordinates (the 'G' cell, no noise).
    pub fn target(&self) -> [f64; 2] {
        self.target
    }
}

impl Task for Maze {
    fn reset_model(&mut self, sim: &mut Sim, rng: &mut ChaCha8Rng) {
        let cells = &self.layout.reset_cells;
        let (r, c) = cells[rng.random_range(0..cells.len())];
        self.qpos_buf = [
            r as f64 + uniform(rng, -0.1, 0.1),
            c as f64 + uniform(rng, -0.1, 0.1),
        ];
        self.qvel_buf = [0.1 * standard_normal(rng), 0.1 * standard_normal(rng)];
        sim.set_state(&self.qpos_buf, &self.qvel_buf)
            .expect("maze state has two positions and two velocities");
    }

    #[inline]
    fn step(&mut self, sim: &mut Sim, action: &[f32]) -> f32 {
        self.clipped_action = [action[0].clamp(-1.0, 1.0), action[1].clamp(-1.0, 1.0)];
        for v in sim.data.qvel_mut() {
            *v = v.clamp(-MAX_SPEED, MAX_SPEED);
        }
        sim.set_ctrl(&self.clipped_action);
        sim.simulate();
        // Post-step sparse reward.
        let qpos = sim.qpos();
        let dist = ((qpos[0] - self.target[0]).powi(2) + (qpos[1] - self.target[1]).powi(2)).sqrt();
        if dist <= GOAL_RADIUS { 1.0 } else { 0.0 }
    }

    #[inline]
    fn observe(&self, sim: &Sim, obs: &mut [f32]) {
        let qpos = sim.qpos();
        let qvel = sim.qvel();
        obs[0] = qpos[0] as f32;
        obs[1] = qpos[1] as f32;
        obs[2] = qvel[0] as f32;
        obs[3] = qvel[1] as f32;
    }
}
