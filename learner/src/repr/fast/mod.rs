//! The plain-Rust encoder + model step: the forward and hand-written backward of Eq. 2–3 and
//! the model loss for the causal Transformer `E_φ` and `P̂`, `R̂`, on the host, on the kit
//! ([`crate::nn`]): its matrix products, dense layers and layer norms ([`crate::nn::gemm()`],
//! [`crate::nn::Dense`], [`crate::nn::LayerNorm`]: the `gemm` crate, the library burn-flex's
//! own matmul calls, on one thread) for `E_φ`, and its [`crate::nn::Mlp`] for `P̂` and `R̂`.
//!
//! The same function as the burn forward and `backward()` of [`super::reference`] (which
//! `learner/tests/repr_fast.rs` holds this one to): the same dropout masks drawn from the
//! same random source in the same order, the same pairing, the same losses and gradients. What
//! burn spends on its per-operation copies, allocations and autodiff bookkeeping is gone: the
//! activations live in a reused [`Workspace`], and each element-wise pass (layer norm, softmax,
//! ReLU, dropout, residuals and their backward) is one loop.
//!
//! Parameters and optimiser moments stay where they are (the burn modules and
//! [`super::adam::FusedAdam`], keyed by parameter id): a step moves the parameters out of the
//! modules ([`HostParams::take`]; burn hands over its buffers without a copy when nothing else
//! holds them), computes the gradients here, runs the fused Adam on the host in place and moves
//! the buffers back ([`HostParams::put_back`]). So `encode`, `decode`, `export_into` and any
//! save/load of the burn state see exactly what was trained, and a step neither copies nor
//! allocates the parameters.
//!
//! # Deviations and decisions
//! - Layer norms use burn's `ε = 1e-5` and the biased variance, as `burn::nn::LayerNorm`.
//! - ReLU's derivative at 0 is 0 and `|x|`'s is `sign(x)` with `sign(0) = 0`, as burn's.
//! - Sums (layer-norm statistics, losses, column sums) are in `f32` in a fixed order; the
//!   result differs from burn's in the last bits, which the tests' tolerance covers.
//!
//! # Layout
//! - this file: the step's input and losses ([`StepInput`], [`StepLosses`]), the models'
//!   forward caches and the step itself ([`step_grads`]: the forward, Eq. 2-3 and the model
//!   loss, and their backward), and [`encode`];
//! - `workspace`: the reused buffers ([`Workspace`]);
//! - `params`: the parameters moved between the burn modules and the host ([`HostParams`]),
//!   and `P̂`, `R̂` as the kit's MLPs over them (`Model`);
//! - `encoder`: `E_φ`'s forward and backward, with causal attention's own two functions;
//! - `ops`: the dense layers and layer norms over `HostParams`' indices, the pruned QKV layer,
//!   dropout products, and the kit's ReLU and reductions re-exported.

mod encoder;
mod ops;
mod params;
mod workspace;

use rand::RngCore;

use super::draws::cyclic_permutation;
use crate::nn::{InputGrad, Write, simd};
use encoder::{encoder_bwd, encoder_fwd};
use ops::axpy;
pub use params::HostParams;
pub use workspace::Workspace;

/// One step's batch and settings.
pub struct StepInput<'a> {
    pub n: usize,
    pub k: usize,
    pub obs_dim: usize,
    /// `[n, obs_dim]`
    pub s_t: &'a [f32],
    /// `[n, obs_dim]`
    pub s_tk: &'a [f32],
    /// `[n]`
    pub reward: &'a [f32],
    /// `[n, k, act_dim]`
    pub chunk: &'a [f32],
    /// `[n, k, act_dim]` for an independent `c_j` batch; `None`: a cyclic permutation of the
    /// batch, drawn after the encoder's forward (as the burn path does).
    pub chunk_j: Option<&'a [f32]>,
    pub gamma: f32,
    /// Eq. 2 on (`acb_loss`).
    pub acb: bool,
    /// The model loss flows into the encoder: `!acb_loss || encoder_prediction_loss`;
    /// otherwise the models' inputs are stop-gradient.
    pub model_grad_into_encoder: bool,
}

/// What the step reports.
#[derive(Debug, Clone, Default)]
pub struct StepLosses {
    pub encoder_loss: Option<f32>,
    pub transition_loss: f32,
    pub reward_loss: f32,
    pub mean_d_hat: Option<f32>,
}

/// `P̂`'s and `R̂`'s forward caches on one input `xin = [s_t, c̄]` (the kit's [`crate::nn::Mlp`]
/// caches: every layer's output, and `x̂`, `1/σ` of `P̂`'s layer norm).
struct ModelCache {
    xin: Vec<f32>,
    transition: Vec<f32>,
    reward: Vec<f32>,
}

/// `P̂(s_t, c̄)` and `R̂(s_t, c̄)` for `xin = [s_t, c̄]` rows.
#[inline(always)]
fn models_fwd(p: &HostParams, xin: Vec<f32>, n: usize, ws: &mut Workspace) -> ModelCache {
    let (t, r) = (&p.layout.transition, &p.layout.reward);
    let mut transition = ws.get(t.mlp.cache_len(n));
    t.mlp.forward(&t.params(p), &xin, n, &mut transition);
    let mut reward = ws.get(r.mlp.cache_len(n));
    r.mlp.forward(&r.params(p), &xin, n, &mut reward);
    ModelCache {
        xin,
        transition,
        reward,
    }
}

impl ModelCache {
    /// `P̂(s_t, c̄)`, `[n, obs_dim]`.
    fn pred<'a>(&'a self, p: &HostParams, n: usize) -> &'a [f32] {
        p.layout.transition.mlp.output(&self.transition, n)
    }

    /// `R̂(s_t, c̄)`, `[n]`.
    fn rew<'a>(&'a self, p: &HostParams, n: usize) -> &'a [f32] {
        p.layout.reward.mlp.output(&self.reward, n)
    }
}

#[inline(always)]
fn model_input(
    s_t: &[f32],
    latent: &[f32],
    rows: impl Iterator<Item = usize>,
    obs: usize,
    lat: usize,
    ws: &mut Workspace,
) -> Vec<f32> {
    let mut xin = ws.get(s_t.len() / obs * (obs + lat));
    for (s, src) in rows.enumerate() {
        let dst = &mut xin[s * (obs + lat)..(s + 1) * (obs + lat)];
        dst[..obs].copy_from_slice(&s_t[s * obs..(s + 1) * obs]);
        dst[obs..].copy_from_slice(&latent[src * lat..(src + 1) * lat]);
    }
    xin
}

/// The gradients of one encoder + model step (the sum of the encoder loss and the model loss,
/// as the burn path back-propagates it), into `grads` (one per parameter of `p`; every one is
/// overwritten, so the buffers can be reused from step to step), and the losses. Dropout masks
/// and the cyclic permutation come from `rng` in the burn path's order.
///
/// On an x86-64 CPU with AVX2 and FMA (the kit's [`simd`]) the step's own loops (not the
/// `gemm` calls, which choose their own kernels, nor the few helpers that stay out of line,
/// such as the dropout draws) are compiled a second time for AVX2+FMA and chosen at run time. Rust neither reorders nor fuses
/// floating-point operations, so both builds do the same arithmetic in the same order and give
/// the same bits.
pub fn step_grads(
    p: &HostParams,
    inp: &StepInput<'_>,
    grads: &mut [Vec<f32>],
    ws: &mut Workspace,
    rng: &mut dyn RngCore,
) -> StepLosses {
    #[cfg(target_arch = "x86_64")]
    if simd().avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (the kit's detection).
        return unsafe { step_grads_avx2(p, inp, grads, ws, rng) };
    }
    step_grads_impl(p, inp, grads, ws, rng)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn step_grads_avx2(
    p: &HostParams,
    inp: &StepInput<'_>,
    grads: &mut [Vec<f32>],
    ws: &mut Workspace,
    rng: &mut dyn RngCore,
) -> StepLosses {
    step_grads_impl(p, inp, grads, ws, rng)
}

#[inline(always)]
fn step_grads_impl(
    p: &HostParams,
    inp: &StepInput<'_>,
    grads: &mut [Vec<f32>],
    ws: &mut Workspace,
    rng: &mut dyn RngCore,
) -> StepLosses {
    let lay = &p.layout;
    let (n, k, obs) = (inp.n, inp.k, inp.obs_dim);
    let lat = lay.head.dout;
    // c̄_i = E(c_i), c̄_j = E(c_j): one encoder pass over n or 2n chunks.
    let (enc, perm) = match inp.chunk_j {
        None => {
            let enc = encoder_fwd(p, inp.chunk, n, k, p.dropout, ws, rng);
            (enc, cyclic_permutation(n, rng))
        }
        Some(cj) => {
            let mut both = ws.get(2 * inp.chunk.len());
            both[..inp.chunk.len()].copy_from_slice(inp.chunk);
            both[inp.chunk.len()..].copy_from_slice(cj);
            let enc = encoder_fwd(p, &both, 2 * n, k, p.dropout, ws, rng);
            ws.put(both);
            (enc, (n..2 * n).collect())
        }
    };
    let latent = &enc.latent;

    // Model loss on [s_t, sg(c̄_i)] (without the ACB loss, c̄_i keeps its gradient).
    let xin = model_input(inp.s_t, latent, 0..n, obs, lat, ws);
    let mc = models_fwd(p, xin, n, ws);
    let (pred, rew) = (mc.pred(p, n), mc.rew(p, n));
    let mut dpred = ws.get(n * obs);
    let mut transition_loss = 0.0f32;
    for ((dp, &pr), &t) in dpred.iter_mut().zip(pred).zip(inp.s_tk) {
        let e = pr - t;
        transition_loss += e * e;
        *dp = 2.0 * e / n as f32;
    }
    transition_loss /= n as f32;
    let mut drew = ws.get(n);
    let mut reward_loss = 0.0f32;
    for ((dr, &r), &t) in drew.iter_mut().zip(rew).zip(inp.reward) {
        let e = r - t;
        reward_loss += e * e;
        *dr = 2.0 * e / n as f32;
    }
    reward_loss /= n as f32;

    let mut dlatent = ws.get(enc.rows * lat);
    dlatent.fill(0.0);
    let mut encoder_loss = None;
    let mut mean_d_hat = None;
    if inp.acb {
        // Eq. 3: d̂ = |R_i − R̂(s_t, c̄_j)| + γ ‖P̂(s_t, c̄_i) − P̂(s_t, c̄_j)‖₂, a constant.
        let xj = model_input(inp.s_t, latent, perm.iter().copied(), obs, lat, ws);
        let mj = models_fwd(p, xj, n, ws);
        let (pred_j, rew_j) = (mj.pred(p, n), mj.rew(p, n));
        let mut loss = 0.0f32;
        let mut dsum = 0.0f32;
        for s in 0..n {
            let pi = &pred[s * obs..(s + 1) * obs];
            let pj = &pred_j[s * obs..(s + 1) * obs];
            let w2 = pi
                .iter()
                .zip(pj)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f32>()
                .sqrt();
            let d_hat = (inp.reward[s] - rew_j[s]).abs() + w2 * inp.gamma;
            dsum += d_hat;
            // Eq. 2: (‖c̄_i − c̄_j‖₁ − d̂)²
            let (ri, rj) = (s, perm[s]);
            let l1: f32 = (0..lat)
                .map(|l| (latent[ri * lat + l] - latent[rj * lat + l]).abs())
                .sum();
            let e = l1 - d_hat;
            loss += e * e;
            let g = 2.0 * e / n as f32;
            for l in 0..lat {
                let diff = latent[ri * lat + l] - latent[rj * lat + l];
                let sg = if diff > 0.0 {
                    g
                } else if diff < 0.0 {
                    -g
                } else {
                    0.0
                };
                dlatent[ri * lat + l] += sg;
                dlatent[rj * lat + l] -= sg;
            }
        }
        encoder_loss = Some(loss / n as f32);
        mean_d_hat = Some(dsum / n as f32);
        release_models(mj, ws);
    }

    // Backward of the models.
    let xdim = obs + lat;
    let mut dxin = if inp.model_grad_into_encoder {
        Some(ws.get(n * xdim))
    } else {
        None
    };
    let (t, r) = (&lay.transition, &lay.reward);
    let mut scratch = ws.get(t.mlp.scratch_len(n).max(r.mlp.scratch_len(n)));
    t.mlp.backward(
        &t.params(p),
        &mc.xin,
        n,
        &mc.transition,
        &dpred,
        &mut t.grads(grads),
        Write::Overwrite,
        InputGrad::maybe(dxin.as_deref_mut(), Write::Overwrite),
        &mut scratch,
    );
    r.mlp.backward(
        &r.params(p),
        &mc.xin,
        n,
        &mc.reward,
        &drew,
        &mut r.grads(grads),
        Write::Overwrite,
        InputGrad::maybe(dxin.as_deref_mut(), Write::Accumulate),
        &mut scratch,
    );
    if let Some(dx) = dxin {
        for s in 0..n {
            axpy(
                1.0,
                &dx[s * xdim + obs..(s + 1) * xdim],
                &mut dlatent[s * lat..(s + 1) * lat],
            );
        }
        ws.put(dx);
    }
    for buf in [dpred, drew, scratch] {
        ws.put(buf);
    }
    release_models(mc, ws);

    encoder_bwd(p, enc, &dlatent, k, grads, ws);
    ws.put(dlatent);
    StepLosses {
        encoder_loss,
        transition_loss,
        reward_loss,
        mean_d_hat,
    }
}

#[inline(always)]
fn release_models(m: ModelCache, ws: &mut Workspace) {
    for buf in [m.xin, m.transition, m.reward] {
        ws.put(buf);
    }
}

/// Chunks per pass of [`encode`]: its activations stay in L2 (at `d_model` 128, `k` 4, about
/// 1.5 MB a pass).
const ENCODE_ROWS: usize = 256;

/// `E_φ(c)` for inference (`Representation::encode`: the range pass, relabelling, `D_r` into
/// `D`): the training forward with dropout off, over `chunks: [n, k, act_dim]` in passes of
/// [`ENCODE_ROWS`] chunks, appended to `out` as `[n, latent]`. The last block runs for the last
/// token only, whose output is the latent (the burn forward computes every token there and
/// keeps the last one); the products are the kit's `gemm`, the loops AVX2+FMA where the CPU has
/// them. `learner/tests/repr_fast.rs` holds it to the burn forward.
pub fn encode(p: &HostParams, chunks: &[f32], n: usize, k: usize, out: &mut Vec<f32>) {
    #[cfg(target_arch = "x86_64")]
    if simd().avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (the kit's detection).
        return unsafe { encode_avx2(p, chunks, n, k, out) };
    }
    encode_impl(p, chunks, n, k, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn encode_avx2(p: &HostParams, chunks: &[f32], n: usize, k: usize, out: &mut Vec<f32>) {
    encode_impl(p, chunks, n, k, out)
}

#[inline(always)]
fn encode_impl(p: &HostParams, chunks: &[f32], n: usize, k: usize, out: &mut Vec<f32>) {
    let per_chunk = chunks.len().checked_div(n).unwrap_or(0);
    let mut ws = Workspace::default();
    // Dropout is off, so nothing is drawn: any RNG does.
    let mut no_draws = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    for start in (0..n).step_by(ENCODE_ROWS) {
        let rows = ENCODE_ROWS.min(n - start);
        let x = &chunks[start * per_chunk..(start + rows) * per_chunk];
        let cache = encoder_fwd(p, x, rows, k, 0.0, &mut ws, &mut no_draws);
        let latent = cache.recycle(&mut ws);
        out.extend_from_slice(&latent);
        ws.put(latent);
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::Device;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::repr::config::AcrConfig;
    use crate::repr::encoder::CausalTransformer;
    use crate::repr::models::BisimModels;

    /// Widths that are not multiples of 8, so every reduction has a tail.
    fn setup() -> (HostParams, Vec<Vec<f32>>) {
        let device = Device::flex();
        let cfg = AcrConfig {
            k: 3,
            d_model: 20,
            d_ff: 36,
            n_layers: 2,
            n_heads: 2,
            dropout: 0.1,
            model_hidden: 24,
            ..AcrConfig::default()
        };
        let enc = CausalTransformer::new(&cfg, 3, 3, &device);
        let models = BisimModels::new(5, 3, cfg.model_hidden, &device);
        let host = HostParams::extract(&enc, &models);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 7;
        let data = [n * 5, n * 5, n, n * 3 * 3]
            .map(|len| (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect());
        (host, data.into())
    }

    fn run(
        host: &HostParams,
        data: &[Vec<f32>],
        grads: &mut [Vec<f32>],
        ws: &mut Workspace,
        avx2: bool,
    ) -> (StepLosses, Vec<u64>) {
        let inp = StepInput {
            n: 7,
            k: 3,
            obs_dim: 5,
            s_t: &data[0],
            s_tk: &data[1],
            reward: &data[2],
            chunk: &data[3],
            chunk_j: None,
            gamma: 0.99,
            acb: true,
            model_grad_into_encoder: true,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let losses = if avx2 {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: only called where the CPU has AVX2.
            unsafe {
                step_grads_avx2(host, &inp, grads, ws, &mut rng)
            }
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!()
        } else {
            step_grads_impl(host, &inp, grads, ws, &mut rng)
        };
        // Where the random stream ended: both must draw the same amount.
        (losses, vec![rng.next_u64()])
    }

    fn bits(losses: &StepLosses, grads: &[Vec<f32>]) -> Vec<u32> {
        let mut out = vec![
            losses.encoder_loss.unwrap().to_bits(),
            losses.transition_loss.to_bits(),
            losses.reward_loss.to_bits(),
            losses.mean_d_hat.unwrap().to_bits(),
        ];
        out.extend(grads.iter().flatten().map(|g| g.to_bits()));
        out
    }

    /// Reused (dirty) workspace buffers and gradient buffers full of NaN give the bits of a
    /// fresh workspace and zeroed gradients, and the AVX2 build of the step gives the bits of
    /// the plain one.
    #[test]
    fn reused_buffers_and_the_avx2_build_give_the_same_bits() {
        let (host, data) = setup();
        let mut ws = Workspace::default();
        let mut grads = host.zero_grads();
        let (l, end) = run(&host, &data, &mut grads, &mut ws, false);
        let reference = bits(&l, &grads);
        assert!(grads.iter().flatten().all(|g| g.is_finite()));
        assert!(grads.iter().flatten().any(|g| *g != 0.0));

        for g in &mut grads {
            g.fill(f32::NAN);
        }
        // Every pooled buffer comes back full of NaN: a read before a write would show.
        assert!(!ws.free.is_empty());
        for buf in ws.free.values_mut().flatten() {
            buf.fill(f32::NAN);
        }
        let (l, end_again) = run(&host, &data, &mut grads, &mut ws, false);
        assert_eq!(end, end_again);
        assert!(
            bits(&l, &grads) == reference,
            "reused buffers changed the step"
        );

        #[cfg(target_arch = "x86_64")]
        if simd().avx2_fma() {
            for g in &mut grads {
                g.fill(f32::NAN);
            }
            for buf in ws.free.values_mut().flatten() {
                buf.fill(f32::NAN);
            }
            let (l, end_avx2) = run(&host, &data, &mut grads, &mut ws, true);
            assert_eq!(end, end_avx2);
            assert!(bits(&l, &grads) == reference, "the AVX2 build differs");
        }
    }
}

