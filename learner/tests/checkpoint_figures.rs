//! The size and speed of a paper-sized checkpoint, written and read back through the real
//! folder (`CheckpointDir::write`, `CheckpointDir::load_latest`). Not a check: a figure for
//! ARCHITECTURE.md, printed by
//! `cargo test -p learner --test checkpoint_figures -- --ignored --nocapture`.

use std::time::Instant;

use learner::replay::{ChunkRecord, ChunkReplay, ReplayDims};
use learner::service::checkpoint::{Checkpoint, CheckpointDir, CheckpointMeta};
use learner::td3::{Td3Config, Td3Dims, Td3State};

/// Pusher's sizes, `k = 4`: `D` and `D_r` full at the paper's 10^5 steps (25 000 chunks each).
const DIMS: ReplayDims = ReplayDims { k: 4, obs_dim: 23, act_dim: 7, latent_dim: 7 };
const CHUNKS: usize = 25_000;

fn full_replay(seed: f32) -> ChunkReplay {
    let ReplayDims { k, obs_dim, act_dim, latent_dim } = DIMS;
    let mut r = ChunkReplay::new(DIMS, CHUNKS).unwrap();
    let states: Vec<f32> = (0..(k + 1) * obs_dim).map(|i| seed + i as f32 * 0.37).collect();
    let z = vec![seed * 0.1; latent_dim];
    let chunk = vec![seed * 0.01; k * act_dim];
    let rewards = vec![-seed; k];
    for i in 0..CHUNKS + 100 {
        r.push(ChunkRecord {
            states: &states,
            z: &z,
            chunk: &chunk,
            rewards: &rewards,
            terminated: false,
            truncated: false,
            policy_version: i as u64,
        })
        .unwrap();
    }
    r
}

#[test]
#[ignore = "a figure, not a check: run with --ignored --nocapture"]
fn a_paper_sized_checkpoint_is_written_and_read_in() {
    let td3 = Td3State::new(Td3Config::default(), 256, Td3Dims { obs_dim: 23, latent_dim: 7, k: 4 }, 1.0, 1).unwrap();
    let meta = CheckpointMeta {
        seq: 1,
        env: "pusher".into(),
        representation: "acr".into(),
        obs_dim: 23,
        act_dim: 7,
        k: 4,
        latent_dim: 7,
        stage1_done: true,
        env_steps: 200_000,
        stage1_env_steps: 100_000,
        stage2_env_steps: 100_000,
        updates: 100_000,
        weights_version: 10,
        actor_policy_version: 9,
        representation_version: 3,
        next_eval_at: 205_000,
        next_repr_update_at: 200_100,
        eval_pending: false,
        eval_returns: vec![-20.0; 40],
        published: vec![(1, 0); 10],
        rng_seed: [7; 32],
        rng_stream: 0,
        rng_word_pos: [12345, 0],
        replay_size: 100_000,
        random_replay_size: CHUNKS as u64,
        launches: 1,
        actor_restarts: 0,
        wall_s: 3600.0,
        complete: false,
    };
    let checkpoint = Checkpoint {
        meta,
        config: "[run]\nenv = \"pusher\"\n".repeat(50),
        // An ACR state is a few MB; its bytes are opaque to the checkpoint.
        repr: Some((0..4_000_000u32).map(|i| i as u8).collect()),
        algorithm: Some(td3.to_bytes().unwrap()),
        d_r: full_replay(1.0),
        d: full_replay(2.0),
    };
    let dir = std::env::temp_dir().join(format!("acr-ckpt-figures-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let folder = CheckpointDir::new(&dir, 1);
    let mut writes = Vec::new();
    let mut reads = Vec::new();
    let mut bytes = 0;
    for _ in 0..3 {
        let started = Instant::now();
        let written = folder.write(&checkpoint).unwrap();
        writes.push(started.elapsed().as_secs_f64());
        bytes = written.bytes;
        let started = Instant::now();
        let loaded = folder.load_latest().unwrap();
        reads.push(started.elapsed().as_secs_f64());
        let (_, back) = loaded.found.unwrap();
        assert_eq!(back.meta, checkpoint.meta);
        assert_eq!(back.d.len(), CHUNKS);
    }
    std::fs::remove_dir_all(&dir).unwrap();
    println!(
        "checkpoint: {:.1} MB; write (serialise, write, fsync, rename) {:?} s; read (read, verify, parse) {:?} s",
        bytes as f64 / 1e6,
        writes.iter().map(|s| (s * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
        reads.iter().map(|s| (s * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
    );
}
