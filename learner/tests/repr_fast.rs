//! The plain-Rust encoder + model step (`learner/src/repr/fast/`, the default) against burn's
//! autodiff (the reference): from the same state, batch and random source (dropout masks,
//! pairing), the same losses, the same gradient of every parameter, and, step after step,
//! the same parameters, read back through the representation's own `encode`.
//!
//! Tolerances: losses to 1e-4 relative; each gradient tensor to `1e-3 · max|g_burn| + 1e-6`
//! in max norm (f32 sums in a different order, through two Transformer blocks); after 20 Adam
//! steps (lr 1e-3 here, ten times the default, to move them) losses to 2e-2 relative and the
//! L1 distance between the two runs' parameters, and encodings, under 5% of how far they moved.

use std::sync::Mutex;

use burn::tensor::Device;
use learner::batch::ChunkBatch;
use learner::repr::{Acr, AcrConfig, EnvDims, PairSource, StepBackend};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBS_DIM: usize = 5;
const ACT_DIM: usize = 3;

fn env() -> EnvDims {
    EnvDims {
        obs_dim: OBS_DIM,
        act_dim: ACT_DIM,
        act_low: vec![-1.0; ACT_DIM],
        act_high: vec![1.0; ACT_DIM],
    }
}

/// `Acr::new` seeds burn's device-wide generator, and burn initialises most parameters lazily,
/// on first read, from that generator: two networks built one after the other, or in parallel
/// test threads, would interleave their draws. So construction and the first read of every
/// encoder and model parameter are serialised here.
static INIT: Mutex<()> = Mutex::new(());

fn new_acr(cfg: &AcrConfig, seed: u64) -> Acr {
    let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
    let acr = Acr::new(cfg.clone(), env(), &Device::flex(), seed).unwrap();
    let _ = acr.named_parameters();
    acr
}

fn small_cfg() -> AcrConfig {
    AcrConfig {
        k: 4,
        d_model: 32,
        d_ff: 64,
        n_layers: 2,
        n_heads: 2,
        model_hidden: 48,
        decoder_hidden: 32,
        encoder_lr: 1e-3,
        model_lr: 1e-3,
        ..AcrConfig::default()
    }
}

fn random_batch(n: usize, k: usize, rng: &mut ChaCha8Rng) -> ChunkBatch {
    let mut u = |len: usize| {
        (0..len)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect::<Vec<_>>()
    };
    ChunkBatch {
        n,
        k,
        obs_dim: OBS_DIM,
        act_dim: ACT_DIM,
        s_t: u(n * OBS_DIM),
        chunk: u(n * k * ACT_DIM),
        reward_sum: u(n),
        s_tk: u(n * OBS_DIM),
    }
}

fn second_chunks(cfg: &AcrConfig, n: usize, rng: &mut ChaCha8Rng) -> Option<Vec<f32>> {
    match cfg.pair_source {
        PairSource::Shuffled => None,
        PairSource::Independent => Some(random_batch(n, cfg.k, rng).chunk),
    }
}

fn close(what: &str, a: Option<f32>, b: Option<f32>) {
    match (a, b) {
        (None, None) => {}
        (Some(a), Some(b)) => {
            let tol = 1e-4 * b.abs().max(1e-3);
            assert!((a - b).abs() <= tol, "{what}: fast {a} vs burn {b}");
        }
        _ => panic!("{what}: fast {a:?} vs burn {b:?}"),
    }
}

/// Gradients of the fast and the burn step from the same state agree, for `cfg`.
fn gradients_agree(cfg: AcrConfig, n: usize) {
    let mut acr = new_acr(&cfg, 11);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // A few steps first, so that layer norms and biases are away from their initial values.
    for _ in 0..3 {
        let b = random_batch(n, cfg.k, &mut rng);
        let j = second_chunks(&cfg, n, &mut rng);
        acr.encoder_model_step(&b, j.as_deref(), &mut rng).unwrap();
    }
    let batch = random_batch(n, cfg.k, &mut rng);
    let j = second_chunks(&cfg, n, &mut rng);
    let mut r_fast = rng.clone();
    let mut r_burn = rng.clone();
    let (m_fast, g_fast) = acr
        .encoder_model_gradients(&batch, j.as_deref(), &mut r_fast, StepBackend::Fast)
        .unwrap();
    let (m_burn, g_burn) = acr
        .encoder_model_gradients(&batch, j.as_deref(), &mut r_burn, StepBackend::Burn)
        .unwrap();
    // Both drew the same amount from the random source.
    assert_eq!(
        r_fast.random::<u64>(),
        r_burn.random::<u64>(),
        "random streams diverged"
    );
    close("encoder loss", m_fast.encoder_loss, m_burn.encoder_loss);
    close(
        "transition loss",
        m_fast.transition_loss,
        m_burn.transition_loss,
    );
    close("reward loss", m_fast.reward_loss, m_burn.reward_loss);
    close("mean d_hat", m_fast.mean_d_hat, m_burn.mean_d_hat);
    assert_eq!(m_fast.encoder_loss.is_some(), cfg.acb_loss);
    assert_eq!(g_fast.len(), g_burn.len());
    // Every parameter of the encoder and the models: 2 + 1 + 12·layers + 2 + 2 + 6 + 6.
    assert_eq!(g_fast.len(), 2 + 1 + 12 * cfg.n_layers + 2 + 2 + 6 + 6);
    for ((name, gf), (name_b, gb)) in g_fast.iter().zip(&g_burn) {
        assert_eq!(name, name_b);
        assert_eq!(gf.len(), gb.len(), "{name}");
        let scale = gb.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let err = gf
            .iter()
            .zip(gb)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            err <= 1e-3 * scale + 1e-6,
            "{name}: max |fast − burn| = {err:e}, max |burn| = {scale:e}"
        );
    }
    // Not a vacuous comparison: the encoder's weights do get a gradient.
    let qkv = &g_burn
        .iter()
        .find(|(n, _)| n == "encoder.blocks.0.qkv.weight")
        .unwrap()
        .1;
    assert!(
        qkv.iter().any(|v| v.abs() > 1e-6),
        "encoder gradient is zero"
    );
}

#[test]
fn gradients_agree_shuffled_pairs_with_dropout() {
    gradients_agree(small_cfg(), 24);
}

#[test]
fn gradients_agree_without_dropout_one_head_three_layers() {
    gradients_agree(
        AcrConfig {
            dropout: 0.0,
            n_heads: 1,
            n_layers: 3,
            k: 8,
            ..small_cfg()
        },
        16,
    );
}

#[test]
fn gradients_agree_independent_pairs() {
    gradients_agree(
        AcrConfig {
            pair_source: PairSource::Independent,
            ..small_cfg()
        },
        20,
    );
}

#[test]
fn gradients_agree_without_the_acb_loss() {
    gradients_agree(
        AcrConfig {
            acb_loss: false,
            ..small_cfg()
        },
        20,
    );
}

#[test]
fn gradients_agree_with_the_prediction_loss_into_the_encoder() {
    gradients_agree(
        AcrConfig {
            encoder_prediction_loss: true,
            ..small_cfg()
        },
        20,
    );
}

#[test]
fn gradients_agree_one_layer_one_token() {
    gradients_agree(
        AcrConfig {
            k: 1,
            n_layers: 1,
            ..small_cfg()
        },
        12,
    );
}

/// Twenty steps with each backend from the same seed and the same batches and random source:
/// the same trajectory. Adam divides each gradient by its own running scale, so an element
/// whose gradient is at rounding level can step either way in the two runs (by up to `lr`);
/// what must hold is that those are few: the parameters' L1 distance between the runs is a
/// small fraction of how far they moved, and so are the encodings (what `encode`, `range` and
/// export read).
#[test]
fn fast_steps_track_burn_steps() {
    let cfg = small_cfg();
    let mut fast = new_acr(&cfg, 21);
    let mut burn = new_acr(&cfg, 21);
    assert_eq!(
        fast.step_backend(),
        StepBackend::Fast,
        "the default is the fast path"
    );
    burn.set_step_backend(StepBackend::Burn);
    let before = fast.named_parameters();
    assert!(
        before == burn.named_parameters(),
        "same seed, different initial parameters"
    );
    let chunks = random_batch(50, cfg.k, &mut ChaCha8Rng::seed_from_u64(9)).chunk;
    let enc_before = fast.encode_chunks(&chunks, 50).unwrap();
    let mut data = ChaCha8Rng::seed_from_u64(2);
    let mut r_fast = ChaCha8Rng::seed_from_u64(3);
    let mut r_burn = ChaCha8Rng::seed_from_u64(3);
    for step in 0..20 {
        let b = random_batch(32, cfg.k, &mut data);
        let mf = fast.encoder_model_step(&b, None, &mut r_fast).unwrap();
        let mb = burn.encoder_model_step(&b, None, &mut r_burn).unwrap();
        let tol = |v: f32| 2e-2 * v.abs().max(1e-2);
        let (ef, eb) = (mf.encoder_loss.unwrap(), mb.encoder_loss.unwrap());
        assert!(
            (ef - eb).abs() <= tol(eb),
            "step {step}: encoder loss {ef} vs {eb}"
        );
        let (tf, tb) = (mf.transition_loss.unwrap(), mb.transition_loss.unwrap());
        assert!(
            (tf - tb).abs() <= tol(tb),
            "step {step}: transition loss {tf} vs {tb}"
        );
    }
    let (after_fast, after_burn) = (fast.named_parameters(), burn.named_parameters());
    let l1 = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| f64::from((x - y).abs()))
            .sum::<f64>()
    };
    let (mut apart, mut moved) = (0.0, 0.0);
    for (((_, pf), (_, pb)), (_, p0)) in after_fast.iter().zip(&after_burn).zip(&before) {
        apart += l1(pf, pb);
        moved += l1(pb, p0);
    }
    println!("parameters: L1 apart {apart:e}, L1 moved {moved:e}");
    assert!(moved > 1.0, "parameters barely moved ({moved})");
    assert!(
        apart <= 0.05 * moved,
        "fast and burn runs apart by {apart:e}, moved {moved:e}"
    );
    let (ef, eb) = (
        fast.encode_chunks(&chunks, 50).unwrap(),
        burn.encode_chunks(&chunks, 50).unwrap(),
    );
    let (apart, moved) = (l1(&ef, &eb), l1(&eb, &enc_before));
    println!("encodings: L1 apart {apart:e}, L1 moved {moved:e}");
    assert!(
        apart <= 0.05 * moved,
        "encodings apart by {apart:e}, moved {moved:e}"
    );
}

#[test]
fn fast_step_refuses_bad_input_and_keeps_the_state() {
    let cfg = small_cfg();
    let mut acr = new_acr(&cfg, 1);
    let before = acr.named_parameters();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let b = random_batch(8, cfg.k, &mut rng);
    let err = acr
        .encoder_model_step(&b, Some(&b.chunk), &mut rng)
        .unwrap_err();
    assert!(err.to_string().contains("c_j"), "{err}");
    let mut short = b.clone();
    short.s_tk.pop();
    let err = acr.encoder_model_step(&short, None, &mut rng).unwrap_err();
    assert!(err.to_string().contains("s_tk"), "{err}");
    assert!(
        before == acr.named_parameters(),
        "a refused step changed the parameters"
    );
}

/// `encode` on the default backend (the plain-Rust forward, dropout off, the last block for
/// the last token only, in passes of 256 chunks) gives the burn forward's latents, for one
/// and for several tokens and blocks, over more chunks than one pass holds.
#[test]
fn the_fast_encode_matches_the_burn_forward() {
    for (k, n_layers, n_heads) in [(4, 2, 2), (1, 1, 1), (8, 3, 1)] {
        let cfg = AcrConfig { k, n_layers, n_heads, ..small_cfg() };
        let mut acr = new_acr(&cfg, 17);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let n = 300;
        let chunks = random_batch(n, k, &mut rng).chunk;
        assert_eq!(acr.step_backend(), StepBackend::Fast);
        let fast = acr.encode_chunks(&chunks, n).unwrap();
        acr.set_step_backend(StepBackend::Burn);
        let burn = acr.encode_chunks(&chunks, n).unwrap();
        assert_eq!(fast.len(), burn.len());
        let scale = burn.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let worst = fast.iter().zip(&burn).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-5 * scale + 1e-6, "k {k}, {n_layers} blocks: max |fast − burn| {worst} (scale {scale})");
        // Chunks on either side of a pass boundary encode alike in one pass of their own.
        acr.set_step_backend(StepBackend::Fast);
        let lat = fast.len() / n;
        let alone = acr.encode_chunks(&chunks[255 * k * ACT_DIM..257 * k * ACT_DIM], 2).unwrap();
        for (a, b) in alone.iter().zip(&fast[255 * lat..257 * lat]) {
            assert!((a - b).abs() <= 1e-5 * scale + 1e-6, "k {k}: {a} alone against {b} in the long run");
        }
    }
}
