//! What the single-step representation tests share (`repr_cond_vae.rs`, `repr_single_step.rs`):
//! the synthetic point-mass MDP, the hand computations the losses are checked against (burn's
//! layers redone in `f64`), and the check that the actors' snapshot decoder decodes what the
//! learner's does. Each test file uses part of it.
#![allow(dead_code)]

use learner::batch::ChunkBatch;
use learner::repr::{EnvDims, Representation};
use protocol::snapshot::{ForwardScratch, PolicyLayout, Snapshot};
use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;

pub const ACT_DIM: usize = 2;
pub const OBS_DIM: usize = 3;

pub fn env() -> EnvDims {
    EnvDims { obs_dim: OBS_DIM, act_dim: ACT_DIM, act_low: vec![-1.0; ACT_DIM], act_high: vec![1.0; ACT_DIM] }
}

/// The point mass: `s' = s + 0.25 · (a_x, a_y, 0)`, `r = −‖s'_xy‖`, states and actions uniform.
pub fn sample(n: usize, rng: &mut dyn RngCore) -> ChunkBatch {
    let mut b = ChunkBatch { n, k: 1, obs_dim: OBS_DIM, act_dim: ACT_DIM, ..ChunkBatch::default() };
    for _ in 0..n {
        let s = [rng.random_range(-1.0f32..1.0), rng.random_range(-1.0f32..1.0), 0.5];
        let a = [rng.random_range(-1.0f32..1.0), rng.random_range(-1.0f32..1.0)];
        let next = [s[0] + 0.25 * a[0], s[1] + 0.25 * a[1], s[2]];
        b.reward_sum.push(-(next[0].powi(2) + next[1].powi(2)).sqrt());
        b.s_tk.extend(next);
        b.s_t.extend_from_slice(&s);
        b.chunk.extend_from_slice(&a);
    }
    b
}

/// Two hand-made rows (obs 2, act 2) for the loss checks.
pub fn hand_batch() -> ChunkBatch {
    ChunkBatch {
        n: 2,
        k: 1,
        obs_dim: 2,
        act_dim: 2,
        s_t: vec![0.5, -1.0, 2.0, 0.25],
        chunk: vec![1.5, 0.2, -0.75, 0.9],
        reward_sum: vec![-0.4, 1.3],
        s_tk: vec![0.75, -0.5, 1.0, 0.5],
    }
}

/// Bounds `[−2, 2] × [0, 1]` (mid `(0, 0.5)`, half `(2, 0.5)`), so that the squashing into them
/// is part of what is checked.
pub fn hand_env() -> EnvDims {
    EnvDims { obs_dim: 2, act_dim: 2, act_low: vec![-2.0, 0.0], act_high: vec![2.0, 1.0] }
}

/// Raw decoder outputs into [`hand_env`]'s bounds: `mid + half · tanh`.
pub fn squash(raw: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let (mid, half) = ([0.0, 0.5], [2.0, 0.5]);
    raw.iter().map(|r| (0..2).map(|j| mid[j] + half[j] * r[j].tanh()).collect()).collect()
}

pub fn host(t: burn::tensor::Tensor<1>) -> Vec<f64> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().unwrap().into_iter().map(f64::from).collect()
}

/// `y = x W + b` for each row of `x` (`[n, din]`), burn's layout (`W: [din, dout]`), then ReLU
/// where asked.
pub fn linear(x: &[Vec<f64>], l: &burn::nn::Linear, relu: bool) -> Vec<Vec<f64>> {
    let [din, dout] = l.weight.dims();
    let w: Vec<f64> = l.weight.val().into_data().convert::<f32>().try_into_vec::<f32>().unwrap().into_iter().map(f64::from).collect();
    let b = host(l.bias.as_ref().unwrap().val());
    x.iter()
        .map(|row| {
            assert_eq!(row.len(), din);
            (0..dout)
                .map(|j| {
                    let y = b[j] + (0..din).map(|i| row[i] * w[i * dout + j]).sum::<f64>();
                    if relu { y.max(0.0) } else { y }
                })
                .collect()
        })
        .collect()
}

/// `x` through ReLU layers, the last one linear.
pub fn mlp(x: &[Vec<f64>], layers: &[burn::nn::Linear]) -> Vec<Vec<f64>> {
    let mut h = x.to_vec();
    for (i, l) in layers.iter().enumerate() {
        h = linear(&h, l, i + 1 < layers.len());
    }
    h
}

/// `LayerNorm` over each row: `(x − mean) / sqrt(var + 1e-5) · γ + β` (burn's, biased variance).
pub fn layer_norm(x: &[Vec<f64>], norm: &burn::nn::LayerNorm) -> Vec<Vec<f64>> {
    let gamma = host(norm.gamma.val());
    let beta = host(norm.beta.as_ref().unwrap().val());
    x.iter()
        .map(|row| {
            let n = row.len() as f64;
            let mean = row.iter().sum::<f64>() / n;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
            row.iter().enumerate().map(|(j, v)| (v - mean) / (var + 1e-5).sqrt() * gamma[j] + beta[j]).collect()
        })
        .collect()
}

/// A flat `[n · d]` buffer as `n` rows of `d`, in `f64`.
pub fn rows(v: &[f32], d: usize) -> Vec<Vec<f64>> {
    v.chunks(d).map(|r| r.iter().map(|&x| f64::from(x)).collect()).collect()
}

/// Row-wise concatenation.
pub fn cat(x: &[Vec<f64>], y: &[Vec<f64>]) -> Vec<Vec<f64>> {
    x.iter().zip(y).map(|(p, q)| p.iter().chain(q).copied().collect()).collect()
}

/// `got` (the learner's, `f32`) equals `want` (the hand computation) to a relative 1e-5.
pub fn close(what: &str, got: f32, want: f64) {
    assert!((f64::from(got) - want).abs() <= 1e-5 * (1.0 + want.abs()), "{what}: {got} against {want}");
}

pub fn rms(x: &[f32], y: &[f32]) -> f32 {
    (x.iter().zip(y).map(|(a, b)| (a - b).powi(2)).sum::<f32>() / x.len() as f32).sqrt()
}

/// Whether the decoder under test reads the state (CVAE, PLAS, LASER, MERLION) or the latent
/// only (PGRA's `f(e)`).
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Reads {
    StateAndLatent,
    LatentOnly,
}

/// The snapshot's decoder, as the actors run it, decodes what the representation decodes, from
/// policy outputs `z` in `[−b, b]` at states of the point mass; a decoder that reads the state
/// gives one latent under two states two actions, one that does not gives one.
pub fn actors_decode_alike(r: &dyn Representation, rng: &mut ChaCha8Rng, reads: Reads) {
    let layout = r.snapshot_layout(&PolicyLayout::deterministic(&[8, 8]));
    assert_eq!(layout.k, 1);
    let mut values = vec![0.0f32; layout.len()];
    r.export_into(&layout, &mut values).unwrap();
    let snap = Snapshot::new(&layout, &values).unwrap();
    assert_eq!(snap.b(), r.range().b);
    let (n, lat) = (300, r.latent_dim());
    let states = sample(n, rng).s_t;
    let b = r.range().b;
    let z: Vec<f32> = (0..n * lat).map(|_| rng.random_range(-b..b)).collect();
    let mut latent = z.clone();
    snap.latent_from_z(&mut latent);
    assert_eq!(latent, r.range().latent_from_z(&z));
    let mine = r.decode(&states, &latent, n).unwrap();
    let mut scratch = ForwardScratch::new(&layout, n);
    let mut theirs = vec![0.0f32; n * ACT_DIM];
    snap.decode(&states, &latent, n, &mut scratch, &mut theirs).unwrap();
    let worst = theirs.iter().zip(&mine).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "the actors' forward differs from the learner's by {worst}");
    let one = r.decode(&states[..OBS_DIM], &latent[..lat], 1).unwrap();
    let two = r.decode(&states[OBS_DIM..2 * OBS_DIM], &latent[..lat], 1).unwrap();
    match reads {
        Reads::StateAndLatent => assert_ne!(one, two, "the decoder does not read the state"),
        Reads::LatentOnly => assert_eq!(one, two, "the decoder reads the state"),
    }
}
