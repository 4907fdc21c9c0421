//! The flat weights snapshot (protocol::snapshot) against the learner's burn forward, and the
//! representation config.

use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use learner::repr::export::{mlp_layout, push_mlp};
use learner::repr::{Acr, AcrConfig, EnvDims, Identity, Representation};
use protocol::snapshot::{ForwardScratch, Snapshot, mlp_forward};

fn pusher_env() -> EnvDims {
    EnvDims {
        obs_dim: 23,
        act_dim: 7,
        act_low: vec![-2.0; 7],
        act_high: vec![2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 1.0],
    }
}

fn small_cfg() -> AcrConfig {
    AcrConfig {
        d_model: 32,
        d_ff: 64,
        model_hidden: 32,
        decoder_hidden: 48,
        ..AcrConfig::default()
    }
}

fn burn_mlp(dims: &[usize], device: &Device) -> Vec<Linear> {
    dims.windows(2)
        .map(|w| LinearConfig::new(w[0], w[1]).init(device))
        .collect()
}

fn burn_forward(layers: &[Linear], x: Tensor<2>) -> Vec<f32> {
    let mut x = x;
    for (i, l) in layers.iter().enumerate() {
        x = l.forward(x);
        if i + 1 < layers.len() {
            x = relu(x);
        }
    }
    x.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn pseudo_random(n: usize, seed: u32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s as f32 / u32::MAX as f32) * 4.0 - 2.0
        })
        .collect()
}

#[test]
fn exported_mlp_forward_equals_burn_forward() {
    let device = Device::flex();
    device.seed(3);
    let layers = burn_mlp(&[23, 256, 256, 7], &device);
    let mut params = Vec::new();
    push_mlp(&layers, &mut params);
    let layout = mlp_layout(&layers);
    assert_eq!((layout.input, layout.widths(), layout.output), (23, vec![256, 256], 7));
    assert_eq!(params.len(), layout.n_params());

    let rows = 17;
    let input = pseudo_random(rows * 23, 11);
    let expected = burn_forward(
        &layers,
        Tensor::from_data(TensorData::new(input.clone(), [rows, 23]), &device),
    );
    let mut scratch = ForwardScratch::for_mlp(&layout, rows);
    let mut out = vec![0.0; rows * 7];
    mlp_forward(&layout, &params, &input, rows, &mut scratch, &mut out).unwrap();
    let max_err = out
        .iter()
        .zip(&expected)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(max_err <= 1e-5, "max |snapshot − burn| = {max_err}");
}

#[test]
fn acr_snapshot_decoder_and_policy_equal_burn() {
    let device = Device::flex();
    let env = pusher_env();
    let mut acr = Acr::new(small_cfg(), env.clone(), &device, 5).unwrap();
    // A range that is not the identity, so that μ and σ matter.
    let chunks = pseudo_random(64 * 4 * 7, 2)
        .iter()
        .map(|x| x.clamp(-1.0, 1.0))
        .collect::<Vec<_>>();
    acr.update_range(&chunks, 64).unwrap();

    let policy = burn_mlp(&[23, 64, 64, 7], &device);
    let layout = acr.snapshot_layout(&protocol::snapshot::PolicyLayout::deterministic(&[64, 64]));
    let mut snapshot = vec![f32::NAN; layout.len()];
    acr.export_into(&layout, &mut snapshot).unwrap();
    let mut policy_params = Vec::new();
    push_mlp(&policy, &mut policy_params);
    snapshot[layout.sections().policy].copy_from_slice(&policy_params);
    assert!(snapshot.iter().all(|v| v.is_finite()), "every section written");

    let snap = Snapshot::with_id(&layout, layout.layout_id(), &snapshot).unwrap();
    assert_eq!(snap.mu(), acr.range().mu.as_slice());
    assert_eq!(snap.b(), acr.range().b);
    let rows = 9;
    let mut scratch = ForwardScratch::new(&layout, rows);

    // Policy: b · tanh(π(s)).
    let obs = pseudo_random(rows * 23, 7);
    let mut z = vec![0.0; rows * 7];
    snap.policy(&obs, rows, &mut scratch, &mut z).unwrap();
    let pre = burn_forward(
        &policy,
        Tensor::from_data(TensorData::new(obs, [rows, 23]), &device),
    );
    for (a, p) in z.iter().zip(&pre) {
        assert!((a - acr.range().b * p.tanh()).abs() <= 1e-5);
    }

    // Decoder: c = D(μ + σ z) against the learner's burn decoder.
    let mut latent = z.clone();
    snap.latent_from_z(&mut latent);
    let mut chunk = vec![0.0; rows * 4 * 7];
    snap.decode(&[], &latent, rows, &mut scratch, &mut chunk).unwrap();
    let expected = acr.decode_latents(&latent, rows).unwrap();
    let max_err = chunk
        .iter()
        .zip(&expected)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(max_err <= 1e-5, "max |snapshot decode − burn decode| = {max_err}");
}

#[test]
fn identity_range_maps_the_unit_box_onto_the_bounds() {
    let env = pusher_env();
    let id = Identity::new(env.clone()).unwrap();
    let r = id.range();
    assert_eq!(r.b, 1.0);
    let low = r.latent_from_z(&[-1.0; 7]);
    let high = r.latent_from_z(&[1.0; 7]);
    assert_eq!(low, env.act_low);
    assert_eq!(high, env.act_high);
    let layout = id.snapshot_layout(&protocol::snapshot::PolicyLayout::deterministic(&[256, 256]));
    let mut snapshot = vec![0.0; layout.len()];
    id.export_into(&layout, &mut snapshot).unwrap();
    let snap = Snapshot::new(&layout, &snapshot).unwrap();
    let mut scratch = ForwardScratch::new(&layout, 1);
    let mut a = vec![0.0; 7];
    snap.decode(&[], &[5.0, -5.0, 0.5, 0.0, 0.0, 0.0, 1.5], 1, &mut scratch, &mut a)
        .unwrap();
    assert_eq!(a, vec![2.0, -2.0, 0.5, 0.0, 0.0, 0.0, 1.0]);

    // Both sit behind the one interface, as trait objects.
    let acr = Acr::new(small_cfg(), env.clone(), &Device::flex(), 1).unwrap();
    let reps: Vec<Box<dyn Representation>> = vec![Box::new(id), Box::new(acr)];
    let names: Vec<_> = reps.iter().map(|r| (r.name(), r.k(), r.latent_dim())).collect();
    assert_eq!(names, vec![("identity", 1, 7), ("acr", 4, 7)]);
}

#[test]
fn config_defaults_are_the_paper_and_errors_name_the_field() {
    let cfg = AcrConfig::default();
    cfg.validate().unwrap();
    assert_eq!((cfg.k, cfg.d_model, cfg.d_ff, cfg.n_layers, cfg.n_heads), (4, 128, 512, 2, 1));
    assert_eq!((cfg.batch_size, cfg.pretrain_encoder_steps), (100, 10_000));
    let parsed: AcrConfig = toml::from_str("k = 8\nencoder = \"mlp\"\nlatent_dim = 5").unwrap();
    assert_eq!((parsed.k, parsed.latent_dim), (8, Some(5)));
    let err = toml::from_str::<AcrConfig>("kk = 8").unwrap_err().to_string();
    assert!(err.contains("kk"), "{err}");
    let bad = AcrConfig { n_heads: 3, ..AcrConfig::default() };
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("acr.n_heads"), "{err}");
    let bad = AcrConfig { gamma: 1.5, ..AcrConfig::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("acr.gamma"));
    assert_eq!(cfg.beta(0, 1000), 1.0);
    assert_eq!(cfg.beta(125, 1000), 0.5);
    assert_eq!(cfg.beta(400, 1000), 0.0);
}

#[test]
fn fused_adamw_matches_burns_adamw() {
    use burn::module::Module;
    use burn::optim::{AdamWConfig, GradientsParams};
    use learner::repr::adam::FusedAdam;

    let device = Device::flex().autodiff();
    device.seed(9);
    let mut a = LinearConfig::new(5, 3).init(&device);
    let mut b = a.clone();
    let mut burn_opt = AdamWConfig::new()
        .with_beta_1(0.9)
        .with_beta_2(0.99)
        .with_epsilon(1e-8)
        .with_weight_decay(1e-2)
        .init();
    let mut fused = FusedAdam::adamw(0.9, 0.99, 1e-8, 1e-2);
    let x = Tensor::<2>::from_data(TensorData::new(pseudo_random(4 * 5, 3), [4, 5]), &device);
    for _ in 0..4 {
        let ga = GradientsParams::from_grads(a.forward(x.clone()).square().sum().backward(), &a);
        a = burn_opt.step(1e-2, a, ga);
        let gb = GradientsParams::from_grads(b.forward(x.clone()).square().sum().backward(), &b);
        b = fused.step(1e-2, b, gb);
    }
    let (mut pa, mut pb) = (Vec::new(), Vec::new());
    push_mlp([&a.valid()], &mut pa);
    push_mlp([&b.valid()], &mut pb);
    let max_err = pa.iter().zip(&pb).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    assert!(max_err < 1e-6, "fused vs burn AdamW after 4 steps: {max_err}");
    assert!(b.weight.is_require_grad(), "parameters stay trainable");
}
