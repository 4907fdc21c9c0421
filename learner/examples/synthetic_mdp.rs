//! Issue 14's synthetic question: on a chunk MDP whose reward ignores the chunk
//! ([`learner::repr::synthetic`]), does ACR's encoder keep the chunk's effect on the state?
//!
//! `cargo run --release -p learner --example synthetic_mdp`, with `STEPS` (`T_E` = `T_D`,
//! default 2000), `SEEDS` (default 3), `LATENTS` (comma-separated latent dims, default `2,6`).
//! For each objective (Eq. 2 alone, as algorithm 1; Eq. 2 with the prediction loss into the
//! encoder; the prediction loss alone, i.e. w/o ACB) it prints the effect fidelity
//! `E‖M(D(E(c)) − c)‖ / E‖M(c' − c)‖` per seed (0: effect kept; about 1: lost), then one JSON
//! line with every figure.
use learner::repr::synthetic::{ChunkMdp, effect_fidelity};
use learner::repr::{Acr, AcrConfig, Representation};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() {
    let env = |name: &str, default: &str| std::env::var(name).unwrap_or_else(|_| default.to_string());
    let steps: usize = env("STEPS", "2000").parse().expect("STEPS: an integer");
    let seeds: u64 = env("SEEDS", "3").parse().expect("SEEDS: an integer");
    let latents: Vec<usize> =
        env("LATENTS", "2,6").split(',').map(|v| v.trim().parse().expect("LATENTS: integers")).collect();
    let objectives = [("eq2", true, false), ("eq2+prediction", true, true), ("prediction (w/o ACB)", false, false)];
    let mut rows = Vec::new();
    println!("synthetic chunk MDP: obs 6, act 2, k 4; T_E = T_D = {steps}; effect fidelity per seed (0 kept, ~1 lost)");
    for &latent in &latents {
        for (name, acb, pred) in objectives {
            let mut values = Vec::new();
            for seed in 0..seeds {
                let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
                let mdp = ChunkMdp::new(6, 2, 4, &mut rng);
                let cfg = AcrConfig {
                    k: 4,
                    latent_dim: Some(latent),
                    pretrain_encoder_steps: steps,
                    pretrain_decoder_steps: steps,
                    range_batch_size: 1000,
                    acb_loss: acb,
                    encoder_prediction_loss: pred,
                    ..AcrConfig::default()
                };
                let mut acr = Acr::new(cfg, mdp.env_dims(), &burn::tensor::Device::flex(), 7 + seed).unwrap();
                let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| Some(mdp.batch(n, rng));
                acr.pretrain(&mut sampler, &mut rng).unwrap();
                values.push(effect_fidelity(&mdp, &acr, 2000, &mut rng).unwrap());
            }
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            println!("latent {latent:2}  {name:22} {}  mean {mean:.3}", values.iter().map(|v| format!("{v:.3}")).collect::<Vec<_>>().join(" "));
            rows.push(serde_json::json!({"latent_dim": latent, "objective": name, "fidelity": values, "mean": mean}));
        }
    }
    println!("{}", serde_json::json!({"bench": "synthetic_mdp", "steps": steps, "rows": rows}));
}
