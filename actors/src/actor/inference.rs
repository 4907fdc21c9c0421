//! Batched, allocation-free inference over one weights snapshot: the latent policy, the
//! exploration noise, the adaptive range and the decoder (docs/acr.md "Stage 2", acting).
//!
//! At a chunk boundary, for the `n` envs of an actor at once:
//! 1. `z = b · tanh(π_ω(s))`                        // [n, latent_dim]
//!    (a squashed Gaussian head: its mode `b · tanh(m)`, the mean's half of its outputs)
//! 2. `z ← clip(z + ε, −b, b)`, `ε ~ N(0, (σ_expl · b)²)` ([`explore`], per env, own RNG);
//!    a squashed Gaussian head instead draws `z = b · tanh(m + exp(clamp(l)) · ε)`,
//!    `ε ~ N(0, 1)` ([`BatchedPolicy::sample_row`], the same RNG)
//! 3. `c̄ = μ + σ ⊙ z`                              // [n, latent_dim]
//! 4. `c = D_ψ(c̄)` (or `D_ψ(s_t, c̄)`), squashed into the action box    // [n, k, act_dim]
//!
//! The arithmetic is exactly that of `protocol::snapshot::Snapshot::{policy, latent_from_z,
//! decode}`: every output of a linear layer is `y_j = b_j`, then `y_j ← y_j + x_i · W_ij` for
//! `i = 0, 1, …` in order (a rounded product, then a rounded sum; never a fused multiply-add),
//! then the same output maps. So a chunk an actor sends can be recomputed bit for bit from its
//! state and the snapshot, on any x86-64 or other CPU. What differs is speed and allocation:
//! - [`linear`] blocks the batch: 4 rows × 16 outputs are accumulated in registers while each
//!   weight row is loaded once, instead of one row at a time through memory; on x86-64 with AVX
//!   it runs on explicit 8-lane vectors, chosen at run time (the order of operations per output
//!   is unchanged, so the bits are too). `mlp_forward` was the actor's main cost.
//! - The last `d_out mod 8` outputs of a layer (7 of the policy's output layer, 4 of the
//!   decoder's on Pusher) run as masked 8-lane vectors, one per row, instead of one scalar
//!   chain per output, each add waiting for the one before: the default networks' forward for
//!   4 envs went from about 25 to 16 µs (CPU time, in-process, weights in cache).
//! - The layouts and section ranges are computed once here: `Snapshot`'s accessors rebuild the
//!   `MlpLayout`s (small `Vec`s) on every call, which would allocate at every chunk boundary.
//!
//! # Deviations and decisions
//! - The Gaussian noise is drawn with the Box–Muller transform in `f64` (one pair of uniforms
//!   per draw, the cosine branch), like the envs' reset noise, because rand 0.9 has no normal
//!   distribution without `rand_distr`. `ε = (σ_expl · b) · n` is formed in `f32`.
//! - The `b` used for the noise scale and the clip is the snapshot's own `b` entry, the same
//!   value the policy's `b · tanh` used.

use protocol::snapshot::{
    Activation, Hidden, MlpLayout, SnapshotError, SnapshotLayout, SnapshotSections, gaussian_draw, layer_norm_row,
    squash_to_bounds,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// One draw of N(0, 1) by the Box–Muller transform (the shared one in `protocol::draws`).
pub use protocol::draws::standard_normal;

/// Exploration (docs/acr.md stage 2): `z ← clip(z + ε, −b, b)` with `ε ~ N(0, std²)`, one draw per
/// latent dimension, in order; `std = σ_expl · b` (`--expl-noise-unit b`, docs/acr.md) or `σ_expl`
/// (`one`), see [`protocol::snapshot::NoiseUnit`]. // z: [latent_dim]
pub fn explore(z: &mut [f32], b: f32, std: f32, rng: &mut ChaCha8Rng) {
    for v in z.iter_mut() {
        let eps = std * standard_normal(rng) as f32;
        *v = (*v + eps).clamp(-b, b);
    }
}

/// A random chunk (stage 1, `D_r`): `k` independent actions, each entry uniform in
/// `[low, high]`, drawn action by action. // actions: [k, act_dim]
///
/// With `scale_min < 1` the whole chunk is then shrunk towards the box's centre by one factor
/// `f = exp(U(ln scale_min, 0))` (log-uniform in `[scale_min, 1]`), drawn after its actions:
/// gentle chunks as often per octave of scale as harsh ones. At `scale_min = 1` nothing more is
/// drawn, so the stream is the uniform policy's exactly.
pub fn random_chunk(actions: &mut [f32], low: &[f32], high: &[f32], scale_min: f32, rng: &mut ChaCha8Rng) {
    for action in actions.chunks_mut(low.len()) {
        for (a, (&lo, &hi)) in action.iter_mut().zip(low.iter().zip(high)) {
            *a = rng.random_range(lo..=hi);
        }
    }
    if scale_min < 1.0 {
        let f = rng.random_range(scale_min.ln()..=0.0).exp();
        for action in actions.chunks_mut(low.len()) {
            for (a, (&lo, &hi)) in action.iter_mut().zip(low.iter().zip(high)) {
                let mid = 0.5 * (lo + hi);
                *a = (mid + f * (*a - mid)).clamp(lo, hi);
            }
        }
    }
}

/// Outputs per register block of [`linear`].
const COLS: usize = 16;

/// One block of `R` rows × [`COLS`] outputs: `y[r, j0..j0+COLS] = b + Σ_i x[r, i] W[i, j]`,
/// accumulated in `i` order, with ReLU if `relu`. `#[inline(always)]` so that each caller below
/// is compiled with its own target features.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn block<const R: usize>(
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    d_in: usize,
    d_out: usize,
    r0: usize,
    j0: usize,
    y: &mut [f32],
    relu: bool,
) {
    let mut acc = [[0.0f32; COLS]; R];
    for row in acc.iter_mut() {
        row.copy_from_slice(&bias[j0..j0 + COLS]);
    }
    for i in 0..d_in {
        let w_row: &[f32; COLS] = w[i * d_out + j0..i * d_out + j0 + COLS].try_into().unwrap();
        for (r, row) in acc.iter_mut().enumerate() {
            let xi = x[(r0 + r) * d_in + i];
            for (a, &wij) in row.iter_mut().zip(w_row) {
                *a += xi * wij;
            }
        }
    }
    for (r, row) in acc.iter().enumerate() {
        let out = &mut y[(r0 + r) * d_out + j0..(r0 + r) * d_out + j0 + COLS];
        for (o, &a) in out.iter_mut().zip(row) {
            *o = if relu { a.max(0.0) } else { a };
        }
    }
}

/// `y = x W + b` (then ReLU if `relu`) for `rows` rows: `x: [rows, d_in]`, `w: [d_in, d_out]`
/// row-major, `b: [d_out]`, `y: [rows, d_out]`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn linear_generic(x: &[f32], w: &[f32], bias: &[f32], rows: usize, d_in: usize, d_out: usize, y: &mut [f32], relu: bool) {
    let full = d_out / COLS * COLS;
    for j0 in (0..full).step_by(COLS) {
        let mut r0 = 0;
        while r0 + 4 <= rows {
            block::<4>(x, w, bias, d_in, d_out, r0, j0, y, relu);
            r0 += 4;
        }
        if r0 + 2 <= rows {
            block::<2>(x, w, bias, d_in, d_out, r0, j0, y, relu);
            r0 += 2;
        }
        if r0 < rows {
            block::<1>(x, w, bias, d_in, d_out, r0, j0, y, relu);
        }
    }
    // The last outputs (d_out not a multiple of COLS), one at a time in the same order.
    for r in 0..rows {
        for j in full..d_out {
            let mut a = bias[j];
            for i in 0..d_in {
                a += x[r * d_in + i] * w[i * d_out + j];
            }
            y[r * d_out + j] = if relu { a.max(0.0) } else { a };
        }
    }
}

/// The same layer with explicit AVX vectors (8 lanes): blocks of 4/2/1 rows × 16 outputs, then
/// 8 outputs, then the last `d_out mod 8` with masked loads, accumulating every output in the
/// order of
/// [`linear_generic`] (`_mm256_mul_ps` then `_mm256_add_ps`: a rounded product, a rounded sum).
#[cfg(target_arch = "x86_64")]
mod avx {
    use std::arch::x86_64::*;

    /// `R` rows × `8·V` outputs starting at `(r0, j0)`.
    ///
    /// # Safety
    /// AVX must be available; `x`, `w`, `bias`, `y` must hold `[rows ≥ r0+R, d_in]`,
    /// `[d_in, d_out]`, `[d_out]` and `[rows, d_out]` floats, with `j0 + 8·V ≤ d_out`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn block<const R: usize, const V: usize>(
        x: *const f32,
        w_base: *const f32,
        w_stride: usize,
        bias: *const f32,
        d_in: usize,
        d_out: usize,
        r0: usize,
        j0: usize,
        y: *mut f32,
        relu: bool,
    ) {
        // SAFETY (whole body): every offset stays inside the extents promised by the caller.
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); V]; R];
            for row in acc.iter_mut() {
                for (v, a) in row.iter_mut().enumerate() {
                    *a = _mm256_loadu_ps(bias.add(j0 + 8 * v));
                }
            }
            for i in 0..d_in {
                let w_row = w_base.add(i * w_stride);
                let mut wv = [_mm256_setzero_ps(); V];
                for (v, slot) in wv.iter_mut().enumerate() {
                    *slot = _mm256_loadu_ps(w_row.add(8 * v));
                }
                for (r, row) in acc.iter_mut().enumerate() {
                    let xi = _mm256_broadcast_ss(&*x.add((r0 + r) * d_in + i));
                    for (a, &wj) in row.iter_mut().zip(&wv) {
                        *a = _mm256_add_ps(*a, _mm256_mul_ps(xi, wj));
                    }
                }
            }
            let zero = _mm256_setzero_ps();
            for (r, row) in acc.iter().enumerate() {
                for (v, &a) in row.iter().enumerate() {
                    let a = if relu { _mm256_max_ps(a, zero) } else { a };
                    _mm256_storeu_ps(y.add((r0 + r) * d_out + j0 + 8 * v), a);
                }
            }
        }
    }

    /// All rows for the outputs `j0 .. j0 + 8·V`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn columns<const V: usize>(
        x: *const f32,
        w_base: *const f32,
        w_stride: usize,
        bias: *const f32,
        rows: usize,
        d_in: usize,
        d_out: usize,
        j0: usize,
        y: *mut f32,
        relu: bool,
    ) {
        // SAFETY: forwarded from the caller's contract.
        unsafe {
            let mut r0 = 0;
            while r0 + 4 <= rows {
                block::<4, V>(x, w_base, w_stride, bias, d_in, d_out, r0, j0, y, relu);
                r0 += 4;
            }
            if r0 + 2 <= rows {
                block::<2, V>(x, w_base, w_stride, bias, d_in, d_out, r0, j0, y, relu);
                r0 += 2;
            }
            if r0 < rows {
                block::<1, V>(x, w_base, w_stride, bias, d_in, d_out, r0, j0, y, relu);
            }
        }
    }

    /// `R` rows × the last `d_out − j0 < 8` outputs, read straight from `w` with masked loads
    /// (lanes past `d_out` load and store nothing): every output is still `b_j`, then
    /// `+ x_i · W_ij` for `i` in order, but the `R × (d_out − j0)` accumulations run side by
    /// side in one vector per row instead of one dependent scalar chain after another.
    ///
    /// # Safety
    /// AVX must be available; the buffers as for [`block`], with `j0 < d_out < j0 + 8`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tail_block<const R: usize>(
        x: *const f32,
        w: *const f32,
        bias: *const f32,
        mask: __m256i,
        d_in: usize,
        d_out: usize,
        r0: usize,
        j0: usize,
        y: *mut f32,
        relu: bool,
    ) {
        // SAFETY (whole body): masked loads and stores touch only the lanes `j0..d_out`.
        unsafe {
            let mut acc = [_mm256_maskload_ps(bias.add(j0), mask); R];
            for i in 0..d_in {
                let wv = _mm256_maskload_ps(w.add(i * d_out + j0), mask);
                for (r, a) in acc.iter_mut().enumerate() {
                    let xi = _mm256_broadcast_ss(&*x.add((r0 + r) * d_in + i));
                    *a = _mm256_add_ps(*a, _mm256_mul_ps(xi, wv));
                }
            }
            let zero = _mm256_setzero_ps();
            for (r, &a) in acc.iter().enumerate() {
                let a = if relu { _mm256_max_ps(a, zero) } else { a };
                _mm256_maskstore_ps(y.add((r0 + r) * d_out + j0), mask, a);
            }
        }
    }

    /// # Safety
    /// AVX must be available and the buffers sized as [`super::linear`] checks.
    #[target_feature(enable = "avx")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn linear(
        x: &[f32],
        w: &[f32],
        packed: Option<&[f32]>,
        bias: &[f32],
        rows: usize,
        d_in: usize,
        d_out: usize,
        y: &mut [f32],
        relu: bool,
    ) {
        let (xp, wp, bp, yp) = (x.as_ptr(), w.as_ptr(), bias.as_ptr(), y.as_mut_ptr());
        let mut j0 = 0;
        // SAFETY: j0 + 16 (or + 8) ≤ d_out in each call; the caller checked the buffer sizes.
        unsafe {
            // A panel of `width` columns from `j0`: contiguous in the packed copy, strided in `w`.
            let panel = |j0: usize, width: usize| match packed {
                Some(p) => (p.as_ptr().add(j0 * d_in), width),
                None => (wp.add(j0), d_out),
            };
            while j0 + 16 <= d_out {
                let (base, stride) = panel(j0, 16);
                columns::<2>(xp, base, stride, bp, rows, d_in, d_out, j0, yp, relu);
                j0 += 16;
            }
            if j0 + 8 <= d_out {
                let (base, stride) = panel(j0, 8);
                columns::<1>(xp, base, stride, bp, rows, d_in, d_out, j0, yp, relu);
                j0 += 8;
            }
        }
        if j0 < d_out {
            let rem = (d_out - j0) as i32;
            // SAFETY: AVX is enabled here; lanes `< rem` lie inside `bias`, each row of `w`
            // and of `y`.
            unsafe {
                let mask = _mm256_setr_epi32(
                    if rem > 0 { -1 } else { 0 },
                    if rem > 1 { -1 } else { 0 },
                    if rem > 2 { -1 } else { 0 },
                    if rem > 3 { -1 } else { 0 },
                    if rem > 4 { -1 } else { 0 },
                    if rem > 5 { -1 } else { 0 },
                    if rem > 6 { -1 } else { 0 },
                    0,
                );
                let mut r0 = 0;
                while r0 + 4 <= rows {
                    tail_block::<4>(xp, wp, bp, mask, d_in, d_out, r0, j0, yp, relu);
                    r0 += 4;
                }
                if r0 + 2 <= rows {
                    tail_block::<2>(xp, wp, bp, mask, d_in, d_out, r0, j0, yp, relu);
                    r0 += 2;
                }
                if r0 < rows {
                    tail_block::<1>(xp, wp, bp, mask, d_in, d_out, r0, j0, yp, relu);
                }
            }
        }
    }
}

/// One linear layer over a batch (see [`linear_generic`]); explicit AVX vectors when the CPU has
/// them (every x86-64 CPU of the last decade), the portable loop otherwise.
#[allow(clippy::too_many_arguments)]
pub fn linear(
    x: &[f32],
    w: &[f32],
    packed: Option<&[f32]>,
    bias: &[f32],
    rows: usize,
    d_in: usize,
    d_out: usize,
    y: &mut [f32],
    relu: bool,
) {
    assert!(
        x.len() >= rows * d_in
            && w.len() == d_in * d_out
            && packed.is_none_or(|p| p.len() >= d_in * d_out)
            && bias.len() == d_out
            && y.len() >= rows * d_out,
        "linear layer buffers do not match [{rows}, {d_in}] x [{d_in}, {d_out}]"
    );
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU supports AVX (checked just above) and the sizes were checked.
        unsafe { avx::linear(x, w, packed, bias, rows, d_in, d_out, y, relu) };
        return;
    }
    linear_generic(x, w, bias, rows, d_in, d_out, y, relu)
}

/// Copies `w` (`[d_in, d_out]` row-major) into panels for the AVX path of [`linear`]: for each
/// block of 16 columns (then one of 8), its `[d_in, width]` rows contiguous, at offset
/// `j0 · d_in`. The last `d_out mod 8` columns are read from `w` itself. Only the addresses the
/// kernel reads change, not the arithmetic.
pub fn pack_panels(w: &[f32], d_in: usize, d_out: usize, packed: &mut [f32]) {
    let mut j0 = 0;
    for width in [16, 8] {
        while j0 + width <= d_out {
            for i in 0..d_in {
                let dst = j0 * d_in + i * width;
                packed[dst..dst + width].copy_from_slice(&w[i * d_out + j0..i * d_out + j0 + width]);
            }
            j0 += width;
            if width == 8 {
                break;
            }
        }
    }
}

/// An MLP in the snapshot's layer convention over `rows` rows; the last layer's pre-activation
/// goes to `out` (`[rows, d_L]`). `a` and `b` are ping-pong buffers of the widest hidden layer.
/// `packed`, if given, holds [`pack_panels`] of each layer's weight at the layer's offset in
/// `params`. A ReLU layer without a norm has its ReLU fused into the product; a layer norm and
/// any other activation run after it, row by row, with the reference's own functions
/// ([`layer_norm_row`], [`Activation::apply`]), so the bits are the reference forward's.
#[allow(clippy::too_many_arguments)]
fn mlp_batched(
    mlp: &MlpLayout,
    params: &[f32],
    packed: Option<&[f32]>,
    input: &[f32],
    rows: usize,
    a: &mut [f32],
    b: &mut [f32],
    out: &mut [f32],
) {
    let n_layers = mlp.n_layers();
    let mut offset = 0;
    let (mut cur, mut next) = (a, b);
    for layer in 0..n_layers {
        let (d_in, d_out) = mlp.layer(layer);
        let w = &params[offset..offset + d_in * d_out]; // [d_in, d_out]
        let p = packed.map(|p| &p[offset..offset + d_in * d_out]);
        let bias = &params[offset + d_in * d_out..offset + d_in * d_out + d_out]; // [d_out]
        let norm_at = offset + d_in * d_out + d_out;
        offset += mlp.layer_params(layer);
        let x: &[f32] = if layer == 0 { input } else { &cur[..rows * d_in] };
        match mlp.after(layer) {
            None => linear(x, w, p, bias, rows, d_in, d_out, out, false),
            Some(h) => {
                let fused = h.activation == Activation::Relu && !h.layer_norm;
                let y = &mut next[..rows * d_out];
                linear(x, w, p, bias, rows, d_in, d_out, y, fused);
                if !fused {
                    for row in y.chunks_exact_mut(d_out) {
                        if h.layer_norm {
                            layer_norm_row(row, &params[norm_at..norm_at + d_out], &params[norm_at + d_out..norm_at + 2 * d_out]);
                        }
                        h.activation.apply(row);
                    }
                }
                std::mem::swap(&mut cur, &mut next);
            }
        }
    }
}

/// The buffers and cached layout of batched inference for up to `max_rows` envs.
#[derive(Debug, Clone)]
pub struct BatchedPolicy {
    layout: SnapshotLayout,
    sections: SnapshotSections,
    policy_mlp: MlpLayout,
    decoder_mlp: Option<MlpLayout>,
    /// [`pack_panels`] of every weight of the policy and decoder sections, at their offsets
    /// (laid out like `snapshot[..decoder.end]`), for the snapshot of version `packed_for`.
    packed: Vec<f32>,
    packed_for: Option<u64>,
    /// Ping-pong activations. // [max_rows, widest hidden layer]
    hidden_a: Vec<f32>,
    hidden_b: Vec<f32>,
    max_rows: usize,
    /// States `s_t`, written by the caller. // [max_rows, obs_dim]
    obs: Vec<f32>,
    /// A squashed Gaussian head's outputs: the mean and the raw log-std of each row, which
    /// [`BatchedPolicy::sample_row`] draws from (empty for a deterministic head).
    /// // [max_rows, 2 · latent_dim]
    head: Vec<f32>,
    /// Latent actions `z`. // [max_rows, latent_dim]
    z: Vec<f32>,
    /// `c̄ = μ + σ ⊙ z`, after `s_t` when the decoder reads the state.
    /// // [max_rows, decoder input]
    latent: Vec<f32>,
    /// Decoded chunks `c`. // [max_rows, k, act_dim]
    chunks: Vec<f32>,
}

impl BatchedPolicy {
    /// Buffers for `max_rows` envs of `layout` (which must be valid).
    pub fn new(layout: &SnapshotLayout, max_rows: usize) -> Result<Self, SnapshotError> {
        layout.validate()?;
        let policy_mlp = layout.policy_mlp();
        Ok(Self {
            sections: layout.sections(),
            head: vec![0.0; if layout.policy.head.is_stochastic() { max_rows * policy_mlp.output_dim() } else { 0 }],
            policy_mlp,
            decoder_mlp: layout.decoder_mlp(),
            packed: vec![0.0; layout.sections().decoder.end],
            packed_for: None,
            hidden_a: vec![0.0; max_rows * max_hidden(layout)],
            hidden_b: vec![0.0; max_rows * max_hidden(layout)],
            max_rows,
            obs: vec![0.0; max_rows * layout.obs_dim],
            z: vec![0.0; max_rows * layout.latent_dim],
            latent: vec![0.0; max_rows * layout.decoder_input_dim()],
            chunks: vec![0.0; max_rows * layout.k * layout.act_dim],
            layout: layout.clone(),
        })
    }

    pub fn layout(&self) -> &SnapshotLayout {
        &self.layout
    }

    /// Whether the policy's head is sampled when acting ([`BatchedPolicy::sample_row`]) rather
    /// than perturbed with exploration noise ([`explore`]).
    pub fn stochastic(&self) -> bool {
        self.layout.policy.head.is_stochastic()
    }

    fn check(&self, snapshot: &[f32], rows: usize) -> Result<(), SnapshotError> {
        if snapshot.len() != self.sections.len {
            return Err(SnapshotError::Length {
                expected: self.sections.len,
                found: snapshot.len(),
            });
        }
        if rows > self.max_rows {
            return Err(SnapshotError::ScratchTooSmall {
                capacity: self.max_rows,
                rows,
            });
        }
        Ok(())
    }

    /// The snapshot's `b`.
    pub fn b(&self, snapshot: &[f32]) -> f32 {
        snapshot[self.sections.b]
    }

    /// Row `row` of the state buffer, to be filled before [`BatchedPolicy::policy`]. // [obs_dim]
    pub fn obs_row_mut(&mut self, row: usize) -> &mut [f32] {
        let d = self.layout.obs_dim;
        &mut self.obs[row * d..(row + 1) * d]
    }

    /// Row `row` of `z`. // [latent_dim]
    pub fn z_row(&self, row: usize) -> &[f32] {
        let d = self.layout.latent_dim;
        &self.z[row * d..(row + 1) * d]
    }

    /// Row `row` of `z`, for the exploration noise. // [latent_dim]
    pub fn z_row_mut(&mut self, row: usize) -> &mut [f32] {
        let d = self.layout.latent_dim;
        &mut self.z[row * d..(row + 1) * d]
    }

    /// Row `row` of the decoded chunks. // [k, act_dim]
    pub fn chunk_row(&self, row: usize) -> &[f32] {
        let d = self.layout.k * self.layout.act_dim;
        &self.chunks[row * d..(row + 1) * d]
    }

    /// Repacks the weights of `snapshot` for the kernel unless version `version` is already
    /// packed (once per new snapshot; no allocation). A version must name one set of values.
    fn prepare(&mut self, snapshot: &[f32], version: u64) {
        if self.packed_for == Some(version) {
            return;
        }
        let regions = [
            (&self.policy_mlp, self.sections.policy.start),
            (self.decoder_mlp.as_ref().unwrap_or(&self.policy_mlp), self.sections.decoder.start),
        ];
        let n_regions = if self.decoder_mlp.is_some() { 2 } else { 1 };
        for (mlp, start) in regions.into_iter().take(n_regions) {
            let mut offset = start;
            for layer in 0..mlp.n_layers() {
                let (d_in, d_out) = mlp.layer(layer);
                let w = &snapshot[offset..offset + d_in * d_out];
                pack_panels(w, d_in, d_out, &mut self.packed[offset..offset + d_in * d_out]);
                offset += mlp.layer_params(layer);
            }
        }
        self.packed_for = Some(version);
    }

    /// Step 1: `z` for the first `rows` states with the snapshot of `version` (its weights are
    /// repacked once per version): `b · tanh(π_ω(s))`, or the mode `b · tanh(m)` of a squashed
    /// Gaussian head (then [`BatchedPolicy::sample_row`] draws a row while training).
    pub fn policy(&mut self, snapshot: &[f32], version: u64, rows: usize) -> Result<(), SnapshotError> {
        self.check(snapshot, rows)?;
        self.prepare(snapshot, version);
        let (obs_dim, latent_dim) = (self.layout.obs_dim, self.layout.latent_dim);
        let outputs = self.policy_mlp.output_dim();
        let stochastic = self.stochastic();
        // A deterministic head's outputs are `z` itself (its map runs in place); a Gaussian
        // head's go to `head`, kept for the draws, and `z` is the mean's map.
        let out = if stochastic { &mut self.head[..rows * outputs] } else { &mut self.z[..rows * latent_dim] };
        let policy = self.sections.policy.clone();
        mlp_batched(
            &self.policy_mlp,
            &snapshot[policy.clone()],
            Some(&self.packed[policy]),
            &self.obs[..rows * obs_dim],
            rows,
            &mut self.hidden_a,
            &mut self.hidden_b,
            out,
        );
        let b = snapshot[self.sections.b];
        let z = &mut self.z[..rows * latent_dim];
        if stochastic {
            for (z_row, head_row) in z.chunks_exact_mut(latent_dim).zip(self.head.chunks_exact(outputs)) {
                for (v, &mean) in z_row.iter_mut().zip(head_row) {
                    *v = b * mean.tanh();
                }
            }
        } else {
            for v in z.iter_mut() {
                *v = b * v.tanh();
            }
        }
        Ok(())
    }

    /// Step 2 for a squashed Gaussian head: row `row` of `z` becomes a draw
    /// `b · tanh(m + exp(clamp(l)) · ε)`, one `ε ~ N(0, 1)` per latent dimension in order from
    /// `rng` ([`protocol::snapshot::gaussian_draw`]). Call after [`BatchedPolicy::policy`];
    /// nothing is drawn for a deterministic head.
    pub fn sample_row(&mut self, snapshot: &[f32], row: usize, rng: &mut ChaCha8Rng) {
        if !self.stochastic() {
            return;
        }
        let l = self.layout.latent_dim;
        let b = snapshot[self.sections.b];
        let (mean, log_std) = self.head[row * 2 * l..(row + 1) * 2 * l].split_at(l);
        for ((z, &m), &ls) in self.z[row * l..(row + 1) * l].iter_mut().zip(mean).zip(log_std) {
            *z = gaussian_draw(m, ls, standard_normal(rng) as f32, b);
        }
    }

    /// Steps 3 and 4: `c = D_ψ(μ + σ ⊙ z)` (or `D_ψ(s, μ + σ ⊙ z)` for a decoder that reads
    /// the state, of the states [`BatchedPolicy::policy`] read) for the first `rows` rows of
    /// `z` (left unchanged).
    pub fn decode(&mut self, snapshot: &[f32], version: u64, rows: usize) -> Result<(), SnapshotError> {
        self.check(snapshot, rows)?;
        self.prepare(snapshot, version);
        let s = &self.sections;
        let (obs_dim, latent_dim, act_dim) = (self.layout.obs_dim, self.layout.latent_dim, self.layout.act_dim);
        let state = if self.layout.decoder.reads_state() { obs_dim } else { 0 };
        let width = state + latent_dim;
        let input = &mut self.latent[..rows * width]; // [rows, (obs_dim +) latent_dim]
        let (mu, sigma) = (&snapshot[s.mu.clone()], &snapshot[s.sigma.clone()]);
        for (r, row) in input.chunks_exact_mut(width).enumerate() {
            row[..state].copy_from_slice(&self.obs[r * obs_dim..r * obs_dim + state]);
            let z = &self.z[r * latent_dim..(r + 1) * latent_dim];
            for (((v, m), sd), &zj) in row[state..].iter_mut().zip(mu).zip(sigma).zip(z) {
                *v = m + sd * zj;
            }
        }
        let (low, high) = (&snapshot[s.act_low.clone()], &snapshot[s.act_high.clone()]);
        let chunks = &mut self.chunks[..rows * self.layout.k * act_dim]; // [rows, k, act_dim]
        match &self.decoder_mlp {
            Some(mlp) => {
                let packed = Some(&self.packed[s.decoder.clone()]);
                mlp_batched(mlp, &snapshot[s.decoder.clone()], packed, input, rows, &mut self.hidden_a, &mut self.hidden_b, chunks);
                squash_to_bounds(chunks, low, high);
            }
            None => {
                // Identity (latent_dim = k · act_dim): each value one action, clamped into the box.
                for (j, (o, &x)) in chunks.iter_mut().zip(input.iter()).enumerate() {
                    *o = x.clamp(low[j % act_dim], high[j % act_dim]);
                }
            }
        }
        Ok(())
    }
}

/// The widest hidden layer of the policy and the decoder (at least 1).
fn max_hidden(layout: &SnapshotLayout) -> usize {
    let widest = |h: &[Hidden]| h.iter().map(|h| h.width).max().unwrap_or(0);
    let decoder = layout.decoder.hidden().map_or(0, widest);
    widest(&layout.policy.hidden).max(decoder).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::snapshot::{DecoderInput, DecoderLayout, ForwardScratch, PolicyHead, PolicyLayout, Snapshot, mlp_forward};
    use rand::SeedableRng;

    fn layout(decoder: DecoderLayout, k: usize) -> SnapshotLayout {
        SnapshotLayout {
            obs_dim: 5,
            act_dim: 3,
            k,
            latent_dim: 3,
            policy: PolicyLayout::deterministic(&[37, 16]),
            decoder,
        }
    }

    fn values(layout: &SnapshotLayout, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut v: Vec<f32> = (0..layout.len()).map(|_| rng.random_range(-0.5..0.5)).collect();
        let s = layout.sections();
        v[s.sigma.clone()].iter_mut().for_each(|x| *x = x.abs() + 0.5);
        v[s.b] = 1.7;
        v[s.act_low.clone()].copy_from_slice(&[-1.0, -2.0, -0.5]);
        v[s.act_high.clone()].copy_from_slice(&[1.0, 2.0, 0.25]);
        v
    }

    /// The batched path equals `Snapshot`'s row-by-row forward bit for bit, for every kind of
    /// head, hidden layer and decoder input, the Gaussian head's draws included.
    #[test]
    fn batched_forward_equals_the_snapshot_forward() {
        let normed = vec![Hidden::new(12, Activation::Elu).normed(), Hidden::new(9, Activation::Tanh)];
        let state_decoder = DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden: normed.clone() };
        let gaussian = PolicyLayout { head: PolicyHead::SquashedGaussian, hidden: vec![Hidden::new(37, Activation::Relu).normed(), Hidden::new(16, Activation::Selu)] };
        let cases = [
            (layout(DecoderLayout::mlp(&[12], Activation::Relu), 4), false),
            (layout(DecoderLayout::mlp(&[12, 9], Activation::Selu), 4), false),
            (layout(DecoderLayout::Identity, 1), false),
            (layout(DecoderLayout::Mlp { input: DecoderInput::Latent, hidden: normed }, 2), false),
            (layout(state_decoder.clone(), 2), false),
            (SnapshotLayout { policy: gaussian.clone(), ..layout(state_decoder, 2) }, true),
            (SnapshotLayout { policy: gaussian, ..layout(DecoderLayout::Identity, 1) }, true),
        ];
        for (l, sampled) in cases {
            let k = l.k;
            let data = values(&l, 3);
            let snap = Snapshot::new(&l, &data).unwrap();
            let rows = 7;
            let mut batched = BatchedPolicy::new(&l, 8).unwrap();
            let obs: Vec<f32> = (0..rows * 5).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
            for r in 0..rows {
                batched.obs_row_mut(r).copy_from_slice(&obs[r * 5..(r + 1) * 5]);
            }
            batched.policy(&data, 1, rows).unwrap();
            let mut scratch = ForwardScratch::new(&l, 1);
            for r in 0..rows {
                let mut z = vec![0.0; 3];
                snap.policy(&obs[r * 5..(r + 1) * 5], 1, &mut scratch, &mut z).unwrap();
                assert_eq!(batched.z_row(r), &z[..], "the mode, {l:?}");
            }
            // A stochastic head's draws: the actor's from its RNG, the reference's of the same ε.
            let mut eps = vec![vec![0.0f32; 3]; rows];
            assert_eq!(batched.stochastic(), sampled);
            for (r, e) in eps.iter_mut().enumerate() {
                let mut rng = ChaCha8Rng::seed_from_u64(100 + r as u64);
                batched.sample_row(&data, r, &mut rng);
                let mut again = ChaCha8Rng::seed_from_u64(100 + r as u64);
                e.iter_mut().for_each(|v| *v = standard_normal(&mut again) as f32);
            }
            batched.decode(&data, 1, rows).unwrap();
            for r in 0..rows {
                let mut z = vec![0.0; 3];
                let noise = sampled.then_some(&eps[r][..]);
                snap.policy_sample(&obs[r * 5..(r + 1) * 5], noise, 1, &mut scratch, &mut z).unwrap();
                assert_eq!(batched.z_row(r), &z[..], "the draw, {l:?}");
                snap.latent_from_z(&mut z);
                let mut chunk = vec![0.0; k * 3];
                snap.decode(&obs[r * 5..(r + 1) * 5], &z, 1, &mut scratch, &mut chunk).unwrap();
                assert_eq!(batched.chunk_row(r), &chunk[..], "{l:?}");
            }
        }
    }

    /// Every row-block path (4, 2, 1 rows; full and partial column blocks) equals `mlp_forward`.
    #[test]
    fn linear_blocks_equal_mlp_forward_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let shapes = [(vec![9, 48, 33, 5], 7), (vec![23, 256, 256, 7], 4), (vec![3, 16], 1), (vec![4, 17, 2], 6), (vec![6, 28, 24, 12], 3)];
        let maps = [Hidden::new(0, Activation::Relu), Hidden::new(0, Activation::Selu), Hidden::new(0, Activation::Tanh).normed()];
        for ((dims, rows), map) in shapes.iter().cloned().flat_map(|s| maps.map(|m| (s.clone(), m))) {
            let hidden = dims[1..dims.len() - 1].iter().map(|&width| Hidden { width, ..map }).collect();
            let mlp = MlpLayout::new(dims[0], hidden, dims[dims.len() - 1]);
            let params: Vec<f32> = (0..mlp.n_params()).map(|_| rng.random_range(-0.3..0.3)).collect();
            let input: Vec<f32> = (0..rows * mlp.input_dim()).map(|_| rng.random_range(-2.0..2.0)).collect();
            let mut expected = vec![0.0; rows * mlp.output_dim()];
            let mut scratch = ForwardScratch::for_mlp(&mlp, rows);
            mlp_forward(&mlp, &params, &input, rows, &mut scratch, &mut expected).unwrap();
            let width = dims.iter().copied().max().unwrap();
            let (mut a, mut b) = (vec![0.0; rows * width], vec![0.0; rows * width]);
            let mut out = vec![0.0; rows * mlp.output_dim()];
            mlp_batched(&mlp, &params, None, &input, rows, &mut a, &mut b, &mut out);
            assert_eq!(out, expected, "{mlp:?} with {rows} rows");
            // With the weights packed into panels.
            let mut packed = vec![0.0; params.len()];
            let mut offset = 0;
            for layer in 0..mlp.n_layers() {
                let (d_in, d_out) = mlp.layer(layer);
                pack_panels(&params[offset..offset + d_in * d_out], d_in, d_out, &mut packed[offset..offset + d_in * d_out]);
                offset += mlp.layer_params(layer);
            }
            out.fill(0.0);
            mlp_batched(&mlp, &params, Some(&packed), &input, rows, &mut a, &mut b, &mut out);
            assert_eq!(out, expected, "{mlp:?} with {rows} rows, packed");
            // The portable path too (the run-time choice above may have taken AVX2).
            let (d_in, d_out) = mlp.layer(0);
            let mut y = vec![0.0; rows * d_out];
            linear_generic(&input, &params[..d_in * d_out], &params[d_in * d_out..d_in * d_out + d_out], rows, d_in, d_out, &mut y, true);
            let mut z = vec![0.0; rows * d_out];
            linear(&input, &params[..d_in * d_out], None, &params[d_in * d_out..d_in * d_out + d_out], rows, d_in, d_out, &mut z, true);
            assert_eq!(y, z);
        }
    }

    #[test]
    fn noise_is_clipped_to_the_box_and_reproducible() {
        let mut a = ChaCha8Rng::seed_from_u64(9);
        let mut b = ChaCha8Rng::seed_from_u64(9);
        let mut z1 = [0.0f32, 1.4, -1.4, 0.1];
        let mut z2 = z1;
        explore(&mut z1, 1.5, 0.5 * 1.5, &mut a);
        explore(&mut z2, 1.5, 0.5 * 1.5, &mut b);
        assert_eq!(z1, z2);
        assert!(z1.iter().all(|v| (-1.5..=1.5).contains(v)));
        assert_ne!(z1, [0.0, 1.4, -1.4, 0.1]);
        // Zero noise leaves z alone (but still clips).
        let mut z3 = [0.3f32, 2.0];
        explore(&mut z3, 1.5, 0.0, &mut a);
        assert_eq!(z3, [0.3, 1.5]);
    }

    #[test]
    fn standard_normal_has_unit_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 200_000;
        let draws: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.01, "mean {mean} var {var}");
    }

    #[test]
    fn random_chunks_stay_inside_the_bounds() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut chunk = [0.0f32; 4 * 2];
        random_chunk(&mut chunk, &[-1.0, 0.0], &[1.0, 3.0], 1.0, &mut rng);
        for a in chunk.chunks(2) {
            assert!((-1.0..=1.0).contains(&a[0]) && (0.0..=3.0).contains(&a[1]));
        }
    }

    /// Log-uniform chunk scales: every chunk stays in the box, the uniform stream is untouched at
    /// `scale_min = 1`, and the chunks' largest offsets from the box's centre spread over the
    /// scales (median near the geometric middle of `[scale_min, 1]`, tails at both ends).
    #[test]
    fn scaled_random_chunks_stay_inside_and_spread_over_scales() {
        let (low, high) = ([-1.0f32, 0.0], [1.0f32, 3.0]);
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(3), ChaCha8Rng::seed_from_u64(3));
        let (mut x, mut y) = ([0.0f32; 8], [0.0f32; 8]);
        random_chunk(&mut x, &low, &high, 1.0, &mut a);
        for row in y.chunks_mut(2) {
            for (v, (&lo, &hi)) in row.iter_mut().zip(low.iter().zip(&high)) {
                *v = b.random_range(lo..=hi);
            }
        }
        assert_eq!(x, y, "scale_min = 1 is the uniform policy, draw for draw");

        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (n, scale_min) = (4000, 0.01f32);
        let mut radii = Vec::with_capacity(n);
        for _ in 0..n {
            let mut chunk = [0.0f32; 8];
            random_chunk(&mut chunk, &low, &high, scale_min, &mut rng);
            let mut r = 0.0f32;
            for a in chunk.chunks(2) {
                assert!((-1.0..=1.0).contains(&a[0]) && (0.0..=3.0).contains(&a[1]), "{a:?}");
                r = r.max(a[0].abs()).max(((a[1] - 1.5) / 1.5).abs());
            }
            radii.push(r);
        }
        // The chunk's largest normalised offset is f times that of a uniform chunk (about 0.9
        // for 8 entries), so its median sits near 0.9 · sqrt(scale_min) = 0.09.
        radii.sort_by(f32::total_cmp);
        let median = radii[n / 2];
        assert!((0.05..0.15).contains(&median), "median offset {median}");
        assert!(radii[n / 50] < 0.02 && radii[n - n / 50] > 0.5, "{} {}", radii[n / 50], radii[n - n / 50]);
    }
}
