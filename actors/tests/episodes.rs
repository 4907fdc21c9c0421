//! Episode length and truncation, and the rejection of bad actions and misplaced steps.

use actors::envs::{self, EnvError, TASK_NAMES};

#[test]
fn episodes_truncate_at_the_time_limit_and_never_terminate() {
    for name in TASK_NAMES {
        let mut env = envs::make(name).unwrap();
        let spec = env.spec().clone();
        for round in 0..2 {
            env.reset(if round == 0 { Some(0) } else { None });
            let zero = vec![0.0; spec.act_dim];
            for t in 1..=spec.max_episode_steps {
                let step = env.step(&zero).unwrap();
                assert!(!step.terminated, "{name}: terminated at step {t}");
                assert_eq!(
                    step.truncated,
                    t == spec.max_episode_steps,
                    "{name}: step {t}"
                );
                assert_eq!(env.elapsed_steps(), t);
            }
            // The episode is over: a further step is an error until reset.
            let err = env.step(&zero).unwrap_err();
            assert!(matches!(err, EnvError::EpisodeOver { .. }), "{name}: {err}");
            let msg = err.to_string();
            assert!(msg.contains(name) && msg.contains("reset"), "{msg}");
        }
    }
}

#[test]
fn a_step_before_reset_is_an_error() {
    for name in TASK_NAMES {
        let mut env = envs::make(name).unwrap();
        let act_dim = env.spec().act_dim;
        let err = env.step(&vec![0.0; act_dim]).unwrap_err();
        assert!(
            matches!(err, EnvError::StepBeforeReset { .. }),
            "{name}: {err}"
        );
        assert!(err.to_string().contains("before reset"), "{err}");
    }
}

#[test]
fn nan_infinite_and_wrong_length_actions_are_rejected() {
    for name in TASK_NAMES {
        let mut env = envs::make(name).unwrap();
        let act_dim = env.spec().act_dim;
        let obs = env.reset(Some(0)).to_vec();
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut action = vec![0.1; act_dim];
            action[act_dim - 1] = bad;
            let err = env.step(&action).unwrap_err();
            let msg = err.to_string();
            assert!(
                matches!(err, EnvError::NonFiniteAction { .. }),
                "{name}: {msg}"
            );
            assert!(
                msg.contains(name)
                    && msg.contains(&format!("index {}", act_dim - 1))
                    && msg.contains("expected finite"),
                "{msg}"
            );
        }
        for len in [0, act_dim - 1, act_dim + 1] {
            let err = env.step(&vec![0.0; len]).unwrap_err();
            let msg = err.to_string();
            assert!(
                matches!(err, EnvError::ActionLength { .. }),
                "{name}: {msg}"
            );
            assert!(
                msg.contains(&format!("has {len} values: expected {act_dim}")),
                "{msg}"
            );
        }
        // Rejected actions change nothing.
        assert_eq!(env.elapsed_steps(), 0);
        assert_eq!(env.obs(), &obs[..]);
        assert!(env.step(&vec![0.0; act_dim]).is_ok());
    }
}

#[test]
fn out_of_range_actions_are_clamped_by_mujoco() {
    // gym passes actions to ctrl unchanged and MuJoCo clamps them to ctrlrange: the physics of
    // an action of 10 equals that of the bound (1), while the control cost sees the raw 10.
    let mut a = envs::make("reacher-vertical").unwrap();
    let mut b = envs::make("reacher-vertical").unwrap();
    a.reset(Some(9));
    b.reset(Some(9));
    let sa = a.step(&[10.0, -10.0]).unwrap();
    let (obs_a, reward_a) = (sa.obs.to_vec(), sa.reward);
    let sb = b.step(&[1.0, -1.0]).unwrap();
    assert_eq!(obs_a, sb.obs);
    assert!(
        (sb.reward - reward_a - 198.0).abs() < 1e-3,
        "{} vs {}",
        sb.reward,
        reward_a
    );
}
