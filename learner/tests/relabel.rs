//! Relabelling (issue 14): after a representation update, the `z` that TD3 samples for an old
//! chunk is the current encoding of its stored raw chunk, standardised with the current range;
//! a cached encoding is reused only within `relabel_max_age` versions, and a slot that is
//! overwritten forgets its cached encoding.

use learner::batch::TransitionBatch;
use learner::replay::{ChunkRecord, ChunkReplay, ReplayDims};
use learner::repr::synthetic::ChunkMdp;
use learner::repr::{Acr, AcrConfig, ReprError, Representation};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const K: usize = 4;
const OBS: usize = 6;
const ACT: usize = 2;
const LATENT: usize = 4;

fn small_acr(mdp: &ChunkMdp, rng: &mut ChaCha8Rng) -> Acr {
    let cfg = AcrConfig {
        k: K,
        latent_dim: Some(LATENT),
        d_model: 32,
        d_ff: 64,
        model_hidden: 64,
        decoder_hidden: 64,
        pretrain_encoder_steps: 30,
        pretrain_decoder_steps: 30,
        range_batch_size: 300,
        batch_size: 50,
        periodic_steps: 20,
        // Large steps so that one periodic update visibly moves the encoder.
        encoder_lr: 3e-3,
        ..AcrConfig::default()
    };
    let mut acr = Acr::new(cfg, mdp.env_dims(), &burn::tensor::Device::flex(), 5).unwrap();
    let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| Some(mdp.batch(n, rng));
    acr.pretrain(&mut sampler, rng).unwrap();
    acr
}

/// A buffer of `n` chunks from the MDP whose stored `z` is a stale marker (9.0).
fn filled(mdp: &ChunkMdp, n: usize, capacity: usize, rng: &mut ChaCha8Rng) -> ChunkReplay {
    let mut d = ChunkReplay::new(ReplayDims { k: K, obs_dim: OBS, act_dim: ACT, latent_dim: LATENT }, capacity).unwrap();
    push_from(mdp, &mut d, n, rng);
    d
}

fn push_from(mdp: &ChunkMdp, d: &mut ChunkReplay, n: usize, rng: &mut ChaCha8Rng) {
    let batch = mdp.batch(n, rng);
    for i in 0..n {
        let mut states = batch.s_t[i * OBS..(i + 1) * OBS].to_vec();
        for _ in 0..K {
            states.extend_from_slice(&batch.s_tk[i * OBS..(i + 1) * OBS]);
        }
        d.push(ChunkRecord {
            states: &states,
            z: &[9.0; LATENT],
            chunk: &batch.chunk[i * K * ACT..(i + 1) * K * ACT],
            rewards: &[0.5; K],
            terminated: false,
            truncated: false,
            policy_version: 1,
        })
        .unwrap();
    }
}

/// The standardised current encoding of each sampled slot's stored chunk.
fn expected_z(acr: &Acr, d: &ChunkReplay, batch: &TransitionBatch) -> Vec<f32> {
    let chunks: Vec<f32> = batch
        .slot
        .iter()
        .flat_map(|&slot| {
            // `record` counts oldest first; the buffer has not wrapped here, so slot = index.
            d.record(slot).unwrap().chunk.to_vec()
        })
        .collect();
    let mut z = acr.encode_chunks(&chunks, batch.n).unwrap();
    acr.range().standardise(&mut z);
    z
}

fn relabel(d: &mut ChunkReplay, batch: &mut TransitionBatch, acr: &Acr, version: u64, max_age: u64) -> usize {
    let mut encode = |s: &[f32], c: &[f32], next: &[f32], n: usize| -> Result<Vec<f32>, ReprError> { acr.encode_transitions(s, c, next, n) };
    let n = d.relabel(batch, version, max_age, &mut encode).unwrap();
    acr.range().standardise(&mut batch.z);
    n
}

fn close(a: &[f32], b: &[f32]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-5 * (1.0 + y.abs()))
}

#[test]
fn an_old_chunk_is_sampled_with_its_current_encoding() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mdp = ChunkMdp::new(OBS, ACT, K, &mut rng);
    let mut acr = small_acr(&mdp, &mut rng);
    let mut d = filled(&mdp, 200, 400, &mut rng);
    let mut batch = TransitionBatch::default();

    // Version 1: the stored marker is replaced by the encoding under the pre-trained encoder.
    d.sample_transitions(64, 0.99, &mut rng, &mut batch).unwrap();
    assert!(batch.z.iter().all(|&z| z == 9.0), "sampling returns the stored z");
    let encoded = relabel(&mut d, &mut batch, &acr, 1, 0);
    let distinct: std::collections::BTreeSet<usize> = batch.slot.iter().copied().collect();
    assert_eq!(encoded, distinct.len(), "each distinct chunk of the batch is encoded once");
    let v1 = expected_z(&acr, &d, &batch);
    assert!(close(&batch.z, &v1), "z is the current standardised encoding");
    assert!(batch.z.iter().all(|z| z.abs() <= acr.range().b), "inside the policy's box");

    // A representation update (encoder, decoder, range) makes version 2.
    let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| Some(mdp.batch(n, rng));
    acr.periodic_update(&mut sampler, &mut rng).unwrap();
    let v2 = expected_z(&acr, &d, &batch);
    let moved = v1.iter().zip(&v2).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(moved > 1e-3, "the update moved the encoding ({moved})");

    // The same old chunks, sampled again under version 2 with max_age 0: re-encoded.
    let slots = batch.slot.clone();
    batch.z.fill(9.0);
    let encoded = relabel(&mut d, &mut batch, &acr, 2, 0);
    assert_eq!(encoded, distinct.len());
    assert_eq!(batch.slot, slots);
    assert!(close(&batch.z, &v2), "after the update z is the new encoding");

    // With max_age 1, version 3 reuses version 2's encodings (only the range is applied anew).
    let encoded = relabel(&mut d, &mut batch, &acr, 3, 1);
    assert_eq!(encoded, 0, "cached encodings within max_age are reused");
    assert!(close(&batch.z, &v2));
    // Version 4 is two versions past them: encoded again.
    assert_eq!(relabel(&mut d, &mut batch, &acr, 4, 1), distinct.len());
}

#[test]
fn an_overwritten_slot_forgets_its_cached_encoding() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mdp = ChunkMdp::new(OBS, ACT, K, &mut rng);
    let acr = small_acr(&mdp, &mut rng);
    let mut d = filled(&mdp, 50, 50, &mut rng);
    let mut batch = TransitionBatch::default();
    d.sample_transitions(200, 0.99, &mut rng, &mut batch).unwrap();
    relabel(&mut d, &mut batch, &acr, 1, 1000);
    // Overwrite every slot with new chunks; the same slots sampled again at the same version
    // must be encoded anew and give the new chunks' encodings.
    push_from(&mdp, &mut d, 50, &mut rng);
    let distinct: std::collections::BTreeSet<usize> = batch.slot.iter().copied().collect();
    assert_eq!(relabel(&mut d, &mut batch, &acr, 1, 1000), distinct.len());
    // After a full wrap the buffer's oldest record is at the head slot, which is 0 again.
    assert!(close(&batch.z, &expected_z(&acr, &d, &batch)));
}

#[test]
fn the_encoder_is_given_each_chunk_with_the_state_it_started_from() {
    // A state-conditioned encoder (a CVAE's `q(z | s, c)`) needs `s_t` beside the chunk: an
    // encoder that returns the first `LATENT` coordinates of the state it is given shows which
    // state relabelling handed it for each slot.
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mdp = ChunkMdp::new(OBS, ACT, K, &mut rng);
    let mut d = filled(&mdp, 40, 100, &mut rng);
    let mut batch = TransitionBatch::default();
    d.sample_transitions(32, 0.99, &mut rng, &mut batch).unwrap();
    let mut seen = 0;
    let mut encode = |s: &[f32], c: &[f32], next: &[f32], n: usize| -> Result<Vec<f32>, ReprError> {
        assert_eq!((s.len(), c.len(), next.len()), (n * OBS, n * K * ACT, n * OBS), "one state, one chunk and one next state per row");
        seen += n;
        Ok(s.chunks_exact(OBS).flat_map(|row| row[..LATENT].to_vec()).collect())
    };
    d.relabel(&mut batch, 1, 0, &mut encode).unwrap();
    assert!(seen > 0);
    for (b, &slot) in batch.slot.iter().enumerate() {
        let s_t = &d.record(slot).unwrap().states[..LATENT];
        assert_eq!(&batch.z[b * LATENT..(b + 1) * LATENT], s_t, "sample {b} (slot {slot}) got its chunk's s_t");
        assert_eq!(&batch.s_t[b * OBS..b * OBS + LATENT], s_t);
    }

    // An encoder of transitions (PGRA's `(s_t, s_{t+k})`) gets each chunk's last state: its
    // `s_{t+k_exec}`, the end of a chunk cut short included.
    let mut encode = |_: &[f32], _: &[f32], next: &[f32], _: usize| -> Result<Vec<f32>, ReprError> {
        Ok(next.chunks_exact(OBS).flat_map(|row| row[..LATENT].to_vec()).collect())
    };
    d.relabel(&mut batch, 2, 0, &mut encode).unwrap();
    let mut short = 0;
    for (b, &slot) in batch.slot.iter().enumerate() {
        let record = d.record(slot).unwrap();
        short += usize::from(record.k_executed() < K);
        let last = &record.states[record.states.len() - OBS..][..LATENT];
        assert_eq!(&batch.z[b * LATENT..(b + 1) * LATENT], last, "sample {b} (slot {slot}) got its chunk's last state");
    }
    eprintln!("{short} of {} samples from chunks cut short", batch.n);
}
