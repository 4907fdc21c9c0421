//! Issue 14's synthetic question, as a test: on a chunk MDP whose reward ignores the chunk
//! (`learner::repr::synthetic`), the only thing that tells chunks apart is their effect on the
//! state. With Eq. 2 alone (algorithm 1's stop-gradient: only the bisimulation loss moves the
//! encoder), the decoded chunks keep little of that effect, even though nothing else competes
//! for the latent; with the prediction loss flowing into the encoder too
//! (`acr.encoder_prediction_loss`) they keep more, and with the prediction loss alone (the
//! "w/o ACB" ablation) most. So the collapse is the objective's, not the task's. This is the
//! measurement the default objective rests on (ARCHITECTURE.md, "Deviations and decisions";
//! `examples/synthetic_mdp.rs` prints the full table over seeds and latent sizes).

use learner::repr::synthetic::{ChunkMdp, effect_fidelity};
use learner::repr::{Acr, AcrConfig, Representation};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn fidelity(acb_loss: bool, encoder_prediction_loss: bool, seed: u64) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
    let mdp = ChunkMdp::new(6, 2, 4, &mut rng);
    let cfg = AcrConfig {
        k: 4,
        latent_dim: Some(6),
        d_model: 64,
        d_ff: 128,
        model_hidden: 128,
        decoder_hidden: 128,
        pretrain_encoder_steps: 1000,
        pretrain_decoder_steps: 1000,
        range_batch_size: 500,
        acb_loss,
        encoder_prediction_loss,
        ..AcrConfig::default()
    };
    let mut acr = Acr::new(cfg, mdp.env_dims(), &burn::tensor::Device::flex(), 7 + seed).unwrap();
    let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| Some(mdp.batch(n, rng));
    acr.pretrain(&mut sampler, &mut rng).unwrap();
    assert_eq!(acr.latent_dim(), 6);
    effect_fidelity(&mdp, &acr, 1000, &mut rng).unwrap()
}

#[test]
fn eq2_alone_loses_the_chunks_effect_and_the_prediction_loss_keeps_it() {
    let eq2 = fidelity(true, false, 0);
    let both = fidelity(true, true, 0);
    let prediction = fidelity(false, false, 0);
    eprintln!(
        "effect fidelity (0 kept, ~1 lost): Eq. 2 alone {eq2:.3}, Eq. 2 + prediction {both:.3}, prediction alone {prediction:.3}"
    );
    assert!(eq2 > 0.5, "Eq. 2 alone kept the effect ({eq2:.3}): the documented finding no longer holds");
    assert!(prediction < 0.35, "the prediction loss alone lost the effect ({prediction:.3})");
    assert!(both < 0.9 * eq2, "adding the prediction loss should keep more than Eq. 2 alone: {both:.3} vs {eq2:.3}");
}
