//! The two places where our code takes a different path from the originals give the same
//! numbers bit for bit: the maze's velocity clip without `set_state`'s `mj_forward`, and the
//! reachers' target as a mocap body instead of a static body moved through `model.body_pos`.

use actors::envs::maze::{MazeEnv, MazeKind};
use actors::envs::reacher::{ReacherEnv, ReacherKind};
use actors::envs::{self, Env};
use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};

#[test]
fn maze_velocity_clip_equals_the_originals_set_state_path() {
    let mut env = MazeEnv::new(MazeKind::Medium).unwrap();
    env.reset(Some(2));
    // Start at 8 m/s toward the wall at (1, 3), so that the clip acts, and keep pushing.
    let start_qpos = [1.0, 1.0];
    let start_qvel = [0.0, 8.0];
    env.set_state(&start_qpos, &start_qvel).unwrap();

    // D4RL's step on the same model: clip a; qvel ← clip(qvel) via set_state (mj_forward);
    // ctrl ← a; mj_step.
    let model = envs::compile_model("maze-medium").unwrap();
    let mut data = MjData::new(&model);
    data.qpos_mut().copy_from_slice(&start_qpos);
    data.qvel_mut().copy_from_slice(&start_qvel);
    data.forward();
    let mut clipped = 0;
    for t in 0..300 {
        let action = if t % 50 < 25 {
            [0.3f32, 1.5]
        } else {
            [-1.0, -0.7]
        };
        let obs = env.step(&action).unwrap().obs.to_vec();
        if data.qvel().iter().any(|v| v.abs() > 5.0) {
            clipped += 1;
        }
        let qvel: Vec<f64> = data.qvel().iter().map(|v| v.clamp(-5.0, 5.0)).collect();
        data.qvel_mut().copy_from_slice(&qvel);
        data.forward();
        for (c, a) in data.ctrl_mut().iter_mut().zip(action) {
            *c = a.clamp(-1.0, 1.0) as f64;
        }
        data.step();
        let reference = [
            data.qpos()[0],
            data.qpos()[1],
            data.qvel()[0],
            data.qvel()[1],
        ];
        let reference: Vec<u32> = reference.iter().map(|&x| (x as f32).to_bits()).collect();
        assert_eq!(
            obs.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            reference,
            "step {t}"
        );
        let qpos_bits: Vec<u64> = env.sim().qpos().iter().map(|x| x.to_bits()).collect();
        assert_eq!(
            qpos_bits,
            data.qpos().iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            "step {t}"
        );
    }
    assert!(clipped > 0, "the clip never acted; the test proves nothing");
}

#[test]
fn mocap_target_equals_a_static_target_moved_through_body_pos() {
    let mut env = ReacherEnv::new(ReacherKind::Vertical).unwrap();
    env.reset(Some(4));
    let qpos0 = env.sim().qpos().to_vec();
    let qvel0 = env.sim().qvel().to_vec();
    let target = env.task().target(env.sim());

    // The original: the target is a static body; reset edits model.body_pos, then set_state.
    let xml = ReacherKind::Vertical.xml().replace(r#" mocap="true""#, "");
    let mut model = MjModel::from_xml_string(&xml).unwrap();
    let target_id = model.name_to_id(MjtObjBase::mjOBJ_BODY, "target").unwrap();
    let tip_id = model
        .name_to_id(MjtObjBase::mjOBJ_BODY, "fingertip")
        .unwrap();
    model.body_pos_mut()[target_id] = target;
    let mut data = MjData::new(&model);
    data.qpos_mut().copy_from_slice(&qpos0);
    data.qvel_mut().copy_from_slice(&qvel0);
    data.forward();

    for t in 0..100 {
        let action = [((t as f32) * 0.37).sin(), ((t as f32) * 0.11).cos()];
        let step = env.step(&action).unwrap();
        let (reward, obs) = (step.reward, step.obs.to_vec());
        // Pre-step reward of the original, from xpos.
        let tip = data.xpos()[tip_id];
        let tgt = data.xpos()[target_id];
        let dist =
            ((tip[0] - tgt[0]).powi(2) + (tip[1] - tgt[1]).powi(2) + (tip[2] - tgt[2]).powi(2))
                .sqrt();
        let ctrl: f64 = action.iter().map(|&a| (a as f64).powi(2)).sum();
        let expected = (-dist - ctrl) as f32;
        for (c, a) in data.ctrl_mut().iter_mut().zip(action) {
            *c = a as f64;
        }
        data.step();
        data.step();
        assert_eq!(reward.to_bits(), expected.to_bits(), "step {t}: reward");
        let tip = data.xpos()[tip_id];
        let tgt = data.xpos()[target_id];
        for i in 0..3 {
            assert_eq!(
                obs[8 + i].to_bits(),
                ((tip[i] - tgt[i]) as f32).to_bits(),
                "step {t}: obs[{}]",
                8 + i
            );
        }
        let bits = |q: &[f64]| q.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(env.sim().qpos()), bits(data.qpos()), "step {t}: qpos");
        assert_eq!(bits(env.sim().qvel()), bits(data.qvel()), "step {t}: qvel");
    }
}
