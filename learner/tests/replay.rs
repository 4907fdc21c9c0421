//! The chunk replay buffer: records, the ring, the three samplers, and the file format.

use std::io::Cursor;

use learner::batch::{ChunkBatch, TransitionBatch};
use learner::frame::FrameError;
use learner::replay::{ChunkRecord, ChunkReplay, ReplayDims, ReplayError, sample_mixed_chunks};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const DIMS: ReplayDims = ReplayDims {
    k: 4,
    obs_dim: 3,
    act_dim: 2,
    latent_dim: 2,
};
const GAMMA: f32 = 0.9;

/// A chunk whose every number encodes where it came from: state `j` of chunk `id` is
/// `[id, j, -1]`, so a sampled row can be traced back by hand.
struct Owned {
    states: Vec<f32>,
    z: Vec<f32>,
    chunk: Vec<f32>,
    rewards: Vec<f32>,
    terminated: bool,
    truncated: bool,
    version: u64,
}

impl Owned {
    fn new(id: f32, k_exec: usize, terminated: bool, truncated: bool) -> Self {
        let mut states = Vec::new();
        for j in 0..=k_exec {
            states.extend_from_slice(&[id, j as f32, -1.0]);
        }
        Self {
            states,
            z: vec![id, -id],
            chunk: (0..DIMS.k * DIMS.act_dim)
                .map(|x| id + x as f32 * 0.01)
                .collect(),
            rewards: (0..k_exec).map(|j| 1.0 + j as f32 + id * 10.0).collect(),
            terminated,
            truncated,
            version: id as u64,
        }
    }

    fn record(&self) -> ChunkRecord<'_> {
        ChunkRecord {
            states: &self.states,
            z: &self.z,
            chunk: &self.chunk,
            rewards: &self.rewards,
            terminated: self.terminated,
            truncated: self.truncated,
            policy_version: self.version,
        }
    }
}

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(7)
}

#[test]
fn push_checks_every_length_and_refuses_a_short_chunk_without_an_end() {
    let mut buf = ChunkReplay::new(DIMS, 4).unwrap();
    let good = Owned::new(1.0, 4, false, false);
    buf.push(good.record()).unwrap();

    let mut rec = good.record();
    rec.states = &good.states[..good.states.len() - 1];
    let err = buf.push(rec).unwrap_err();
    assert!(err.to_string().contains("`states`"), "{err}");

    let mut rec = good.record();
    rec.z = &good.z[..1];
    assert!(buf.push(rec).unwrap_err().to_string().contains("`z`"));

    let mut rec = good.record();
    rec.chunk = &good.chunk[..3];
    assert!(buf.push(rec).unwrap_err().to_string().contains("`chunk`"));

    let mut rec = good.record();
    rec.rewards = &[];
    assert!(buf.push(rec).unwrap_err().to_string().contains("`rewards`"));

    // Two steps of a four-step chunk with no episode end: refused.
    let short = Owned::new(2.0, 2, false, false);
    let err = buf.push(short.record()).unwrap_err();
    assert!(err.to_string().contains("neither flag"), "{err}");
    assert_eq!(buf.len(), 1);

    assert!(matches!(
        ChunkReplay::new(ReplayDims { k: 0, ..DIMS }, 4),
        Err(ReplayError::InvalidDims { .. })
    ));
}

#[test]
fn the_ring_overwrites_the_oldest_and_keeps_its_counts() {
    let mut buf = ChunkReplay::new(DIMS, 3).unwrap();
    let recs = [
        Owned::new(1.0, 4, false, false),
        Owned::new(2.0, 2, false, true),
        Owned::new(3.0, 4, false, false),
        Owned::new(4.0, 1, true, false),
        Owned::new(5.0, 4, false, false),
    ];
    for r in &recs {
        buf.push(r.record()).unwrap();
    }
    assert_eq!(buf.len(), 3);
    let versions: Vec<u64> = (0..3)
        .map(|i| buf.record(i).unwrap().policy_version)
        .collect();
    assert_eq!(versions, [3, 4, 5]);
    assert_eq!(buf.record(1).unwrap(), recs[3].record());
    assert!(buf.record(3).is_none());
    assert_eq!(buf.n_full_chunks(), 2);
    assert_eq!(buf.n_transitions(), 4 + 1 + 4);
}

/// The hand computation of Eq. 5's pieces for sample `i` of chunk `rec`.
fn expected_row(rec: &Owned, i: usize) -> (f32, f32) {
    let k_exec = rec.rewards.len();
    let mut sum = 0.0;
    for j in 0..k_exec - i {
        sum += GAMMA.powi(j as i32) * rec.rewards[i + j];
    }
    let discount = if rec.terminated {
        0.0
    } else {
        GAMMA.powi((k_exec - i) as i32)
    };
    (sum, discount)
}

#[test]
fn transition_samples_match_a_hand_computation_for_every_i() {
    // A full chunk, one cut short by a time limit (bootstrapped from s_{t+2}), and a terminal
    // one (not bootstrapped).
    let recs = [
        Owned::new(1.0, 4, false, false),
        Owned::new(2.0, 2, false, true),
        Owned::new(3.0, 3, true, false),
    ];
    let mut buf = ChunkReplay::new(DIMS, 8).unwrap();
    for r in &recs {
        buf.push(r.record()).unwrap();
    }
    let mut batch = TransitionBatch::default();
    buf.sample_transitions(2000, GAMMA, &mut rng(), &mut batch)
        .unwrap();
    assert_eq!(
        (batch.n, batch.k, batch.obs_dim, batch.latent_dim),
        (2000, 4, 3, 2)
    );

    let mut seen = std::collections::HashSet::new();
    for b in 0..batch.n {
        let id = batch.s_t[b * 3];
        let rec = &recs[id as usize - 1];
        let i = batch.step[b] as usize;
        assert!(
            i < rec.rewards.len(),
            "step {i} of a chunk that ran {}",
            rec.rewards.len()
        );
        seen.insert((id as usize, i));
        let (sum, discount) = expected_row(rec, i);
        assert!(
            (batch.reward_sum[b] - sum).abs() < 1e-5,
            "reward sum of ({id}, {i})"
        );
        assert!(
            (batch.discount[b] - discount).abs() < 1e-6,
            "discount of ({id}, {i})"
        );
        let k_exec = rec.rewards.len() as f32;
        assert_eq!(&batch.s_i[b * 3..b * 3 + 3], &[id, i as f32, -1.0]);
        assert_eq!(&batch.s_next[b * 3..b * 3 + 3], &[id, k_exec, -1.0]);
        assert_eq!(&batch.s_t[b * 3..b * 3 + 3], &[id, 0.0, -1.0]);
        assert_eq!(&batch.z[b * 2..b * 2 + 2], &[id, -id]);
    }
    // Every valid pair appears, and no other.
    assert_eq!(seen.len(), 4 + 2 + 3);

    // Spot values, written out: chunk 2 (rewards 21, 22, truncated), i = 1: y's reward part
    // is 22 and the bootstrap factor γ^1; chunk 3 (terminal), i = 0: 31 + 0.9·32 + 0.81·33.
    assert_eq!(expected_row(&recs[1], 1), (22.0, 0.9));
    let (s, d) = expected_row(&recs[2], 0);
    assert!((s - (31.0 + 0.9 * 32.0 + 0.81 * 33.0)).abs() < 1e-4 && d == 0.0);
}

#[test]
fn transition_sampling_is_uniform_over_pairs() {
    let mut buf = ChunkReplay::new(DIMS, 8).unwrap();
    buf.push(Owned::new(1.0, 4, false, false).record()).unwrap();
    buf.push(Owned::new(2.0, 1, true, false).record()).unwrap();
    let mut batch = TransitionBatch::default();
    buf.sample_transitions(20_000, GAMMA, &mut rng(), &mut batch)
        .unwrap();
    let short = (0..batch.n).filter(|&b| batch.s_t[b * 3] == 2.0).count();
    let frac = short as f64 / batch.n as f64;
    // One pair out of five belongs to the short chunk.
    assert!(
        (frac - 0.2).abs() < 0.015,
        "fraction from the one-step chunk: {frac}"
    );
}

#[test]
fn sampling_reuses_the_batch_storage() {
    let mut buf = ChunkReplay::new(DIMS, 8).unwrap();
    buf.push(Owned::new(1.0, 4, false, false).record()).unwrap();
    let mut rng = rng();
    let mut batch = TransitionBatch::default();
    buf.sample_transitions(64, GAMMA, &mut rng, &mut batch)
        .unwrap();
    let ptrs = [
        batch.s_i.as_ptr(),
        batch.s_next.as_ptr(),
        batch.s_t.as_ptr(),
        batch.z.as_ptr(),
    ];
    buf.sample_transitions(64, GAMMA, &mut rng, &mut batch)
        .unwrap();
    assert_eq!(
        ptrs,
        [
            batch.s_i.as_ptr(),
            batch.s_next.as_ptr(),
            batch.s_t.as_ptr(),
            batch.z.as_ptr()
        ]
    );
    let mut chunks = ChunkBatch::default();
    buf.sample_chunks(64, GAMMA, &mut rng, &mut chunks).unwrap();
    let p = chunks.chunk.as_ptr();
    buf.sample_chunks(32, GAMMA, &mut rng, &mut chunks).unwrap();
    assert_eq!(p, chunks.chunk.as_ptr());
    assert_eq!(chunks.s_t.len(), 32 * 3);
}

#[test]
fn chunk_batches_hold_only_full_chunks_with_their_discounted_sum() {
    let mut buf = ChunkReplay::new(DIMS, 8).unwrap();
    let mut batch = ChunkBatch::default();
    buf.push(Owned::new(2.0, 2, false, true).record()).unwrap();
    let err = buf
        .sample_chunks(4, GAMMA, &mut rng(), &mut batch)
        .unwrap_err();
    assert!(err.to_string().contains("full k = 4 steps"), "{err}");

    let full = Owned::new(1.0, 4, false, false);
    buf.push(full.record()).unwrap();
    buf.sample_chunks(50, GAMMA, &mut rng(), &mut batch)
        .unwrap();
    assert_eq!(
        (batch.n, batch.k, batch.obs_dim, batch.act_dim),
        (50, 4, 3, 2)
    );
    let r = 11.0 + 0.9 * 12.0 + 0.81 * 13.0 + 0.729 * 14.0;
    for b in 0..50 {
        assert_eq!(&batch.s_t[b * 3..b * 3 + 3], &[1.0, 0.0, -1.0]);
        assert_eq!(&batch.s_tk[b * 3..b * 3 + 3], &[1.0, 4.0, -1.0]);
        assert_eq!(&batch.chunk[b * 8..b * 8 + 8], &full.chunk[..]);
        assert!((batch.reward_sum[b] - r).abs() < 1e-4);
    }
}

#[test]
fn the_beta_mix_takes_beta_n_from_d_r_and_the_rest_from_d() {
    let mut d_r = ChunkReplay::new(DIMS, 8).unwrap();
    let mut d = ChunkReplay::new(DIMS, 8).unwrap();
    d_r.push(Owned::new(1.0, 4, false, false).record()).unwrap();
    let mut batch = ChunkBatch::default();
    // At the start β = 1 and D may still be empty.
    sample_mixed_chunks(&d_r, &d, 1.0, 10, GAMMA, &mut rng(), &mut batch).unwrap();
    assert!((0..10).all(|b| batch.s_t[b * 3] == 1.0));
    assert!(sample_mixed_chunks(&d_r, &d, 0.5, 10, GAMMA, &mut rng(), &mut batch).is_err());

    d.push(Owned::new(2.0, 4, false, false).record()).unwrap();
    sample_mixed_chunks(&d_r, &d, 0.3, 10, GAMMA, &mut rng(), &mut batch).unwrap();
    let from_r = (0..10).filter(|&b| batch.s_t[b * 3] == 1.0).count();
    let from_d = (0..10).filter(|&b| batch.s_t[b * 3] == 2.0).count();
    assert_eq!((from_r, from_d), (3, 7));
    sample_mixed_chunks(&d_r, &d, 0.0, 10, GAMMA, &mut rng(), &mut batch).unwrap();
    assert!((0..10).all(|b| batch.s_t[b * 3] == 2.0));
    assert!(sample_mixed_chunks(&d_r, &d, 1.5, 10, GAMMA, &mut rng(), &mut batch).is_err());
}

fn wrapped_buffer() -> ChunkReplay {
    let mut buf = ChunkReplay::new(DIMS, 5).unwrap();
    for id in 1..=8 {
        let k_exec = if id % 3 == 0 { 2 } else { 4 };
        buf.push(Owned::new(id as f32, k_exec, id % 2 == 0 && k_exec < 4, k_exec < 4).record())
            .unwrap();
    }
    buf
}

fn to_bytes(buf: &ChunkReplay) -> Vec<u8> {
    let mut bytes = Vec::new();
    buf.write_to(&mut bytes).unwrap();
    bytes
}

fn read(bytes: &[u8]) -> Result<ChunkReplay, ReplayError> {
    ChunkReplay::read_from(Cursor::new(bytes))
}

#[test]
fn a_written_buffer_reads_back_record_for_record() {
    let buf = wrapped_buffer();
    let bytes = to_bytes(&buf);
    let back = ChunkReplay::read_matching(Cursor::new(&bytes), DIMS).unwrap();
    assert_eq!(back.dims(), buf.dims());
    assert_eq!(back.capacity(), buf.capacity());
    assert_eq!(back.len(), buf.len());
    assert_eq!(back.n_full_chunks(), buf.n_full_chunks());
    assert_eq!(back.n_transitions(), buf.n_transitions());
    for i in 0..buf.len() {
        assert_eq!(back.record(i), buf.record(i), "record {i}");
    }
    // The ring goes on where it stopped: the next push replaces the oldest.
    let mut back = back;
    back.push(Owned::new(9.0, 4, false, false).record())
        .unwrap();
    assert_eq!(back.record(0).unwrap().policy_version, 5);
    assert_eq!(back.record(4).unwrap().policy_version, 9);

    // An empty buffer and one not yet full (no wrap) too; and through a file.
    let empty = ChunkReplay::new(DIMS, 3).unwrap();
    assert!(read(&to_bytes(&empty)).unwrap().is_empty());
    let mut partial = ChunkReplay::new(DIMS, 5).unwrap();
    for id in 1..=3 {
        partial.push(Owned::new(id as f32, 4, false, false).record()).unwrap();
    }
    let path = std::env::temp_dir().join(format!("acr-replay-test-{}.replay", std::process::id()));
    partial.write_to(std::fs::File::create(&path).unwrap()).unwrap();
    let back = ChunkReplay::load(&path, DIMS).unwrap();
    std::fs::remove_file(&path).unwrap();
    assert_eq!(back.len(), 3);
    for i in 0..3 {
        assert_eq!(back.record(i), partial.record(i), "record {i}");
    }
}

#[test]
fn a_damaged_or_foreign_file_is_a_clear_error() {
    let bytes = to_bytes(&wrapped_buffer());

    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x10;
    let err = read(&flipped).unwrap_err();
    assert!(matches!(err, ReplayError::Frame(FrameError::Checksum { .. })), "{err}");
    assert!(err.to_string().contains("damaged: checksum mismatch"), "{err}");

    let mut header = bytes.clone();
    header[20] ^= 1;
    let err = read(&header).unwrap_err();
    assert!(matches!(err, ReplayError::Frame(FrameError::Checksum { .. })), "{err}");

    let err = read(&bytes[..bytes.len() - 3]).unwrap_err();
    assert!(err.to_string().contains("damaged: truncated"), "{err}");

    let mut longer = bytes.clone();
    longer.push(0);
    assert!(read(&longer).is_err());

    let err = read(&b"{\"not\": \"a replay buffer\"}"[..]).unwrap_err();
    assert!(err.to_string().contains("not a chunk replay buffer file (expected the magic \"ACRCHUNK\""), "{err}");

    let mut version = bytes.clone();
    version[8] = 1;
    let err = read(&version).unwrap_err();
    assert!(matches!(err, ReplayError::Frame(FrameError::Version { found: 1, expected: 2, .. })), "{err}");
    assert!(err.to_string().contains("format version 1 is no longer read"), "{err}");

    let other = ReplayDims { obs_dim: 5, ..DIMS };
    let err = ChunkReplay::read_matching(Cursor::new(&bytes), other).unwrap_err();
    assert!(matches!(err, ReplayError::DimsMismatch { .. }), "{err}");

    let err = ChunkReplay::load(std::path::Path::new("/nonexistent/d.replay"), DIMS).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/d.replay"), "{err}");
}
