//! Flat weights snapshots (issue 9): the `[f32]` layout the learner publishes and the actors
//! read, and a plain-Rust forward over it.
//!
//! An actor acts at every chunk boundary with `z = π(s)` (plus its own noise, clipped to
//! `[-b, b]`), `c̄ = μ + σ ⊙ z` and `c = D(c̄)`. Everything it needs for that is in one snapshot:
//!
//! | section | length | meaning |
//! |---|---|---|
//! | policy | `Σ (d_in·d_out + d_out)` over its layers | latent policy MLP `obs_dim → … → latent_dim`, output `b·tanh` |
//! | decoder | same, or 0 for [`DecoderLayout::Identity`] | decoder MLP `latent_dim → … → k·act_dim` (ReLU between layers, or SeLU for [`DecoderLayout::SeluMlp`]), output `tanh` scaled to the bounds |
//! | `μ` | `latent_dim` | centre of the adaptive range |
//! | `σ` | `latent_dim` | scale of the adaptive range |
//! | `b` | 1 | half-width of the policy's output box `[-b, b]^latent_dim` |
//! | `act_low` | `act_dim` | lower action bound |
//! | `act_high` | `act_dim` | upper action bound |
//!
//! **The convention for every linear layer** (the learner's exporter and every other producer
//! follow it): for each layer in order, its weight as `[d_in, d_out]` row-major (burn's `Linear`
//! weight layout, `y = x W + b`), then its bias `[d_out]`. Hidden layers are followed by ReLU;
//! the last layer's output goes through the section's output map.
//!
//! [`SnapshotLayout::layout_id`] is a stable 64-bit FNV-1a hash of the architecture (not of the
//! values), so an actor refuses a snapshot built for another network.
//!
//! Architecture invariant: this module knows nothing of burn or MuJoCo, and its forward does not
//! allocate: the caller owns the [`ForwardScratch`] buffers and the output.

use std::ops::Range;
use crate::ids::fnv1a64;

/// What can go wrong when reading a snapshot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SnapshotError {
    #[error("weights snapshot: expected {expected} floats for this layout, found {found}")]
    Length { expected: usize, found: usize },
    #[error("weights snapshot: expected layout id {expected:#018x}, found {found:#018x}")]
    LayoutId { expected: u64, found: u64 },
    #[error("weights snapshot `{what}`: expected {expected} floats, found {found}")]
    Buffer {
        what: &'static str,
        expected: usize,
        found: usize,
    },
    #[error(
        "weights snapshot: action bound {index} is [{low}, {high}]: expected finite bounds with low ≤ high and a finite width"
    )]
    Bounds { index: usize, low: f32, high: f32 },
    #[error("weights snapshot: b = {b}, expected a finite b > 0")]
    Bound { b: f32 },
    #[error("weights snapshot scratch: sized for {capacity} rows, asked for {rows}")]
    ScratchTooSmall { capacity: usize, rows: usize },
    #[error("weights snapshot layout: field `{field}` must be at least 1, found 0")]
    ZeroDim { field: &'static str },
    #[error(
        "weights snapshot layout: an identity decoder needs latent_dim = k · act_dim (k · {act_dim}), found k = {k}, latent_dim = {latent_dim}"
    )]
    Identity {
        k: usize,
        latent_dim: usize,
        act_dim: usize,
    },
}

/// The activation after every hidden layer of an MLP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Activation {
    /// `max(x, 0)`.
    #[default]
    Relu,
    /// `λ x` for `x > 0`, `λ α (eˣ − 1)` otherwise, with PyTorch's `λ = 1.0507009873554805`,
    /// `α = 1.6732632423543772` (DynE's action decoder).
    Selu,
}

/// SeLU's `λ` (PyTorch's `torch.nn.SELU`, in `f32`).
pub const SELU_SCALE: f32 = 1.050_700_987_355_480_5;
/// SeLU's `α`.
pub const SELU_ALPHA: f32 = 1.673_263_242_354_377_2;

impl Activation {
    /// Applies the activation in place. One definition, shared by every forward that has to
    /// give the same bits (the reference forward here, the actors' batched one).
    #[inline]
    pub fn apply(self, x: &mut [f32]) {
        match self {
            Activation::Relu => x.iter_mut().for_each(|v| *v = v.max(0.0)),
            Activation::Selu => x.iter_mut().for_each(|v| *v = selu(*v)),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Activation::Relu => "relu",
            Activation::Selu => "selu",
        }
    }
}

/// SeLU of one value (see [`Activation::Selu`]).
#[inline]
pub fn selu(x: f32) -> f32 {
    if x > 0.0 { SELU_SCALE * x } else { SELU_SCALE * (SELU_ALPHA * x.exp_m1()) }
}

/// An MLP: `dims = [d_0, d_1, …, d_L]`, `L` linear layers, `activation` between them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MlpLayout {
    pub dims: Vec<usize>,
    pub activation: Activation,
}

impl MlpLayout {
    /// `input → hidden… → output`, ReLU between the layers.
    pub fn new(input: usize, hidden: &[usize], output: usize) -> Self {
        let mut dims = Vec::with_capacity(hidden.len() + 2);
        dims.push(input);
        dims.extend_from_slice(hidden);
        dims.push(output);
        Self { dims, activation: Activation::Relu }
    }

    /// The same with another hidden activation.
    pub fn with_activation(self, activation: Activation) -> Self {
        Self { activation, ..self }
    }

    /// Number of floats: `Σ d_in·d_out + d_out`.
    pub fn n_params(&self) -> usize {
        self.dims.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    pub fn input_dim(&self) -> usize {
        self.dims[0]
    }

    pub fn output_dim(&self) -> usize {
        *self.dims.last().expect("an MLP layout has at least two dims")
    }

    fn max_width(&self) -> usize {
        self.dims.iter().copied().max().unwrap_or(0)
    }
}

/// How an actor turns a latent chunk `c̄` into an action chunk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DecoderLayout {
    /// No decoder: `latent_dim = k · act_dim`, `c = clamp(c̄, low, high)` per action (plain TD3
    /// with `k = 1`; TD3 over raw `k`-step chunks otherwise).
    Identity,
    /// `D_ψ`: MLP `latent_dim → hidden… → k·act_dim`, output `mid + half ⊙ tanh(·)`.
    Mlp { hidden: Vec<usize> },
    /// The same with SeLU after every hidden layer instead of ReLU (DynE's action decoder).
    SeluMlp { hidden: Vec<usize> },
}

impl DecoderLayout {
    /// The hidden widths of an MLP decoder; `None` for the identity.
    pub fn hidden(&self) -> Option<&[usize]> {
        match self {
            DecoderLayout::Identity => None,
            DecoderLayout::Mlp { hidden } | DecoderLayout::SeluMlp { hidden } => Some(hidden),
        }
    }

    /// The hidden activation of an MLP decoder; `None` for the identity.
    pub fn activation(&self) -> Option<Activation> {
        match self {
            DecoderLayout::Identity => None,
            DecoderLayout::Mlp { .. } => Some(Activation::Relu),
            DecoderLayout::SeluMlp { .. } => Some(Activation::Selu),
        }
    }

    /// An MLP decoder of `hidden` widths with `activation`.
    pub fn mlp(hidden: Vec<usize>, activation: Activation) -> Self {
        match activation {
            Activation::Relu => DecoderLayout::Mlp { hidden },
            Activation::Selu => DecoderLayout::SeluMlp { hidden },
        }
    }
}

impl std::fmt::Display for DecoderLayout {
    /// `identity`, `MLP 256x256 (ReLU)`, `MLP 400x300 (SeLU)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DecoderLayout::Identity => f.write_str("identity"),
            DecoderLayout::Mlp { hidden } => write!(f, "MLP {} (ReLU)", widths(hidden)),
            DecoderLayout::SeluMlp { hidden } => write!(f, "MLP {} (SeLU)", widths(hidden)),
        }
    }
}

/// Hidden widths as `256x256` (`none` for none).
fn widths(hidden: &[usize]) -> String {
    if hidden.is_empty() {
        return "none".into();
    }
    hidden.iter().map(usize::to_string).collect::<Vec<_>>().join("x")
}

/// The architecture a snapshot was built for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SnapshotLayout {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Chunk length `k`.
    pub k: usize,
    pub latent_dim: usize,
    /// Hidden widths of the latent policy `π_ω` (TD3's default: `[256, 256]`).
    pub policy_hidden: Vec<usize>,
    pub decoder: DecoderLayout,
}

/// Where each part lies in the flat buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SnapshotSections {
    pub policy: Range<usize>,
    pub decoder: Range<usize>,
    pub mu: Range<usize>,
    pub sigma: Range<usize>,
    pub b: usize,
    pub act_low: Range<usize>,
    pub act_high: Range<usize>,
    pub len: usize,
}

impl SnapshotLayout {
    /// Where `self` and `other` differ, in words, field by field: `k: 4 here, 2 there; decoder:
    /// MLP 256x256 (ReLU) here, identity there` (empty when they are the same layout).
    pub fn differences(&self, other: &Self, here: &str, there: &str) -> String {
        let mut out: Vec<String> = Vec::new();
        let mut field = |name: &str, a: String, b: String| {
            if a != b {
                out.push(format!("{name}: {a} {here}, {b} {there}"));
            }
        };
        field("observation size", self.obs_dim.to_string(), other.obs_dim.to_string());
        field("action size", self.act_dim.to_string(), other.act_dim.to_string());
        field("chunk length k", self.k.to_string(), other.k.to_string());
        field("latent size", self.latent_dim.to_string(), other.latent_dim.to_string());
        field("policy hidden widths", widths(&self.policy_hidden), widths(&other.policy_hidden));
        field("decoder", self.decoder.to_string(), other.decoder.to_string());
        out.join("; ")
    }

    /// Checks that no dimension is zero (an identity decoder also needs `k = 1` and
    /// `latent_dim = act_dim`).
    pub fn validate(&self) -> Result<(), SnapshotError> {
        for (field, v) in [
            ("obs_dim", self.obs_dim),
            ("act_dim", self.act_dim),
            ("k", self.k),
            ("latent_dim", self.latent_dim),
        ] {
            if v == 0 {
                return Err(SnapshotError::ZeroDim { field });
            }
        }
        if self.policy_hidden.contains(&0) {
            return Err(SnapshotError::ZeroDim {
                field: "policy_hidden",
            });
        }
        match &self.decoder {
            DecoderLayout::Identity => {
                if self.latent_dim != self.k * self.act_dim {
                    return Err(SnapshotError::Identity {
                        k: self.k,
                        latent_dim: self.latent_dim,
                        act_dim: self.act_dim,
                    });
                }
            }
            DecoderLayout::Mlp { hidden } | DecoderLayout::SeluMlp { hidden } => {
                if hidden.contains(&0) {
                    return Err(SnapshotError::ZeroDim {
                        field: "decoder.hidden",
                    });
                }
            }
        }
        Ok(())
    }

    pub fn policy_mlp(&self) -> MlpLayout {
        MlpLayout::new(self.obs_dim, &self.policy_hidden, self.latent_dim)
    }

    /// `None` for the identity decoder.
    pub fn decoder_mlp(&self) -> Option<MlpLayout> {
        let (hidden, activation) = (self.decoder.hidden()?, self.decoder.activation()?);
        Some(MlpLayout::new(self.latent_dim, hidden, self.k * self.act_dim).with_activation(activation))
    }

    pub fn sections(&self) -> SnapshotSections {
        let n_policy = self.policy_mlp().n_params();
        let n_decoder = self.decoder_mlp().map_or(0, |m| m.n_params());
        let policy = 0..n_policy;
        let decoder = policy.end..policy.end + n_decoder;
        let mu = decoder.end..decoder.end + self.latent_dim;
        let sigma = mu.end..mu.end + self.latent_dim;
        let b = sigma.end;
        let act_low = b + 1..b + 1 + self.act_dim;
        let act_high = act_low.end..act_low.end + self.act_dim;
        let len = act_high.end;
        SnapshotSections {
            policy,
            decoder,
            mu,
            sigma,
            b,
            act_low,
            act_high,
            len,
        }
    }

    /// Total number of floats.
    pub fn len(&self) -> usize {
        self.sections().len
    }

    /// Never true for a valid layout; here for clippy's `len_without_is_empty`.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A stable hash of the architecture: FNV-1a 64 over a canonical description
    /// (format version, dims, hidden widths, decoder kind, output maps).
    pub fn layout_id(&self) -> u64 {
        let decoder = match &self.decoder {
            DecoderLayout::Identity => "identity".to_string(),
            DecoderLayout::Mlp { hidden } | DecoderLayout::SeluMlp { hidden } => {
                let activation = self.decoder.activation().unwrap_or_default().name();
                format!("mlp{hidden:?}-{activation}-tanh_bounds")
            }
        };
        let text = format!(
            "acr-snapshot-v1;wlayout=in_out_rowmajor+bias;obs={};act={};k={};latent={};\
             policy={:?}-relu-b_tanh;decoder={};tail=mu,sigma,b,act_low,act_high",
            self.obs_dim, self.act_dim, self.k, self.latent_dim, self.policy_hidden, decoder
        );
        fnv1a64(text.as_bytes())
    }

    fn max_width(&self) -> usize {
        let p = self.policy_mlp().max_width();
        let d = self.decoder_mlp().map_or(0, |m| m.max_width());
        p.max(d)
    }
}

/// Two ping-pong activation buffers, sized once for `max_rows` rows of the widest layer.
#[derive(Debug, Clone)]
pub struct ForwardScratch {
    a: Vec<f32>,
    b: Vec<f32>,
    max_rows: usize,
    width: usize,
}

impl ForwardScratch {
    pub fn new(layout: &SnapshotLayout, max_rows: usize) -> Self {
        let width = layout.max_width();
        Self {
            a: vec![0.0; width * max_rows],
            b: vec![0.0; width * max_rows],
            max_rows,
            width,
        }
    }

    /// Scratch for one MLP alone (e.g. to check an exporter against burn).
    pub fn for_mlp(mlp: &MlpLayout, max_rows: usize) -> Self {
        let width = mlp.max_width();
        Self {
            a: vec![0.0; width * max_rows],
            b: vec![0.0; width * max_rows],
            max_rows,
            width,
        }
    }
}

/// Runs one MLP stored in the layer convention above over `rows` input rows; writes the last
/// layer's *pre-activation* output into `out` (`[rows, d_L]`). `mlp.activation` after every
/// hidden layer.
pub fn mlp_forward(
    mlp: &MlpLayout,
    params: &[f32],
    input: &[f32],
    rows: usize,
    scratch: &mut ForwardScratch,
    out: &mut [f32],
) -> Result<(), SnapshotError> {
    check_len("mlp params", params.len(), mlp.n_params())?;
    check_len("mlp input", input.len(), rows * mlp.input_dim())?;
    check_len("mlp output", out.len(), rows * mlp.output_dim())?;
    if rows > scratch.max_rows || mlp.max_width() > scratch.width {
        return Err(SnapshotError::ScratchTooSmall {
            capacity: scratch.max_rows,
            rows,
        });
    }
    let n_layers = mlp.dims.len() - 1;
    let mut offset = 0;
    let (mut cur, mut next) = (&mut scratch.a, &mut scratch.b);
    cur[..input.len()].copy_from_slice(input);
    for layer in 0..n_layers {
        let (d_in, d_out) = (mlp.dims[layer], mlp.dims[layer + 1]);
        let weight = &params[offset..offset + d_in * d_out]; // [d_in, d_out]
        let bias = &params[offset + d_in * d_out..offset + d_in * d_out + d_out]; // [d_out]
        offset += d_in * d_out + d_out;
        let last = layer + 1 == n_layers;
        for r in 0..rows {
            let x = &cur[r * d_in..(r + 1) * d_in];
            let y: &mut [f32] = if last {
                &mut out[r * d_out..(r + 1) * d_out]
            } else {
                &mut next[r * d_out..(r + 1) * d_out]
            };
            y.copy_from_slice(bias);
            // y = x W + b, accumulated row by row of W so the inner loop is contiguous.
            for (i, &xi) in x.iter().enumerate() {
                let w_row = &weight[i * d_out..(i + 1) * d_out];
                for (yj, &wij) in y.iter_mut().zip(w_row) {
                    *yj += xi * wij;
                }
            }
            if !last {
                mlp.activation.apply(y);
            }
        }
        std::mem::swap(&mut cur, &mut next);
    }
    Ok(())
}

fn check_len(what: &'static str, found: usize, expected: usize) -> Result<(), SnapshotError> {
    if found == expected {
        Ok(())
    } else {
        Err(SnapshotError::Buffer {
            what,
            expected,
            found,
        })
    }
}

/// A checked view of one flat snapshot.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot<'a> {
    layout: &'a SnapshotLayout,
    data: &'a [f32],
}

impl<'a> Snapshot<'a> {
    /// Wraps `data`, checking its length against `layout` and its tail ([`check_tail`]).
    pub fn new(layout: &'a SnapshotLayout, data: &'a [f32]) -> Result<Self, SnapshotError> {
        let expected = layout.len();
        if data.len() != expected {
            return Err(SnapshotError::Length {
                expected,
                found: data.len(),
            });
        }
        check_tail(layout, data)?;
        Ok(Self { layout, data })
    }

    /// Like [`Snapshot::new`], but first refuses a snapshot whose sender announced another
    /// layout id.
    pub fn with_id(
        layout: &'a SnapshotLayout,
        announced_id: u64,
        data: &'a [f32],
    ) -> Result<Self, SnapshotError> {
        let expected = layout.layout_id();
        if announced_id != expected {
            return Err(SnapshotError::LayoutId {
                expected,
                found: announced_id,
            });
        }
        Self::new(layout, data)
    }

    pub fn layout(&self) -> &SnapshotLayout {
        self.layout
    }

    pub fn mu(&self) -> &'a [f32] {
        &self.data[self.layout.sections().mu]
    }

    pub fn sigma(&self) -> &'a [f32] {
        &self.data[self.layout.sections().sigma]
    }

    pub fn b(&self) -> f32 {
        self.data[self.layout.sections().b]
    }

    pub fn act_low(&self) -> &'a [f32] {
        &self.data[self.layout.sections().act_low]
    }

    pub fn act_high(&self) -> &'a [f32] {
        &self.data[self.layout.sections().act_high]
    }

    /// `z = b · tanh(π(s))` for `rows` states. `obs: [rows, obs_dim]`, `z: [rows, latent_dim]`.
    pub fn policy(
        &self,
        obs: &[f32],
        rows: usize,
        scratch: &mut ForwardScratch,
        z: &mut [f32],
    ) -> Result<(), SnapshotError> {
        let s = self.layout.sections();
        mlp_forward(
            &self.layout.policy_mlp(),
            &self.data[s.policy],
            obs,
            rows,
            scratch,
            z,
        )?;
        let b = self.data[s.b];
        for v in z.iter_mut() {
            *v = b * v.tanh();
        }
        Ok(())
    }

    /// `c̄ = μ + σ ⊙ z`, in place over `[rows, latent_dim]`.
    pub fn latent_from_z(&self, z_to_latent: &mut [f32]) {
        let (mu, sigma) = (self.mu(), self.sigma());
        for row in z_to_latent.chunks_mut(self.layout.latent_dim) {
            for ((v, m), s) in row.iter_mut().zip(mu).zip(sigma) {
                *v = m + s * *v;
            }
        }
    }

    /// `c = D(c̄)` for `rows` latents. `latent: [rows, latent_dim]`, `chunk: [rows, k, act_dim]`.
    /// Every output lies inside `[act_low, act_high]`.
    pub fn decode(
        &self,
        latent: &[f32],
        rows: usize,
        scratch: &mut ForwardScratch,
        chunk: &mut [f32],
    ) -> Result<(), SnapshotError> {
        let s = self.layout.sections();
        let (low, high) = (&self.data[s.act_low.clone()], &self.data[s.act_high.clone()]);
        match self.layout.decoder_mlp() {
            None => {
                check_len("decoder input", latent.len(), rows * self.layout.latent_dim)?;
                check_len("decoder output", chunk.len(), rows * self.layout.k * self.layout.act_dim)?;
                // latent_dim = k · act_dim: each latent value is one action component.
                let act_dim = self.layout.act_dim;
                for (j, (o, &x)) in chunk.iter_mut().zip(latent).enumerate() {
                    *o = x.clamp(low[j % act_dim], high[j % act_dim]);
                }
            }
            Some(mlp) => {
                mlp_forward(&mlp, &self.data[s.decoder], latent, rows, scratch, chunk)?;
                squash_to_bounds(chunk, low, high);
            }
        }
        Ok(())
    }
}

/// Checks what the forward relies on in a snapshot's tail: `b` finite and positive, every action
/// bound finite with `low ≤ high` and a finite width (the decoder's output map and clamps would
/// otherwise panic or produce non-finite actions). `data` has the layout's length.
pub fn check_tail(layout: &SnapshotLayout, data: &[f32]) -> Result<(), SnapshotError> {
    let s = layout.sections();
    let b = data[s.b];
    if !(b.is_finite() && b > 0.0) {
        return Err(SnapshotError::Bound { b });
    }
    let (low, high) = (&data[s.act_low], &data[s.act_high]);
    for (index, (&lo, &hi)) in low.iter().zip(high).enumerate() {
        if !(lo.is_finite() && hi.is_finite() && lo <= hi && (hi - lo).is_finite()) {
            return Err(SnapshotError::Bounds { index, low: lo, high: hi });
        }
    }
    Ok(())
}

/// `a = mid + half ⊙ tanh(x)` per action dimension, over `[.., act_dim]` rows; the result is
/// clamped as well so that rounding can never leave the box.
pub fn squash_to_bounds(x: &mut [f32], low: &[f32], high: &[f32]) {
    let act_dim = low.len();
    for row in x.chunks_mut(act_dim) {
        for (j, v) in row.iter_mut().enumerate() {
            let mid = 0.5 * (high[j] + low[j]);
            let half = 0.5 * (high[j] - low[j]);
            *v = (mid + half * v.tanh()).clamp(low[j], high[j]);
        }
    }
}

/// What the exploration noise's std (and the learner's target smoothing noise) is relative
/// to: the policy's bound `b` (docs/acr.md) or one (absolute in the policy's coordinates; for ACR's
/// standardised `z`, the latent's std). The learner's `td3.noise_unit`, the actor's
/// `--expl-noise-unit`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseUnit {
    /// Relative to the policy's bound `b`.
    B,
    /// Absolute, in the policy's coordinates.
    One,
}

impl NoiseUnit {
    /// The unit's size for a policy bounded by `b`.
    pub fn scale(self, b: f32) -> f32 {
        match self {
            NoiseUnit::B => b,
            NoiseUnit::One => 1.0,
        }
    }

    /// Its name as the config and the actor's `--expl-noise-unit` spell it.
    pub fn name(self) -> &'static str {
        match self {
            NoiseUnit::B => "b",
            NoiseUnit::One => "one",
        }
    }
}

impl std::str::FromStr for NoiseUnit {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "b" => Ok(NoiseUnit::B),
            "one" => Ok(NoiseUnit::One),
            other => Err(format!("unknown noise unit '{other}': expected b or one")),
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_snapshot_with_inverted_or_unbounded_action_bounds_or_a_bad_b_is_refused() {
        // Found by the weights fuzz target: decode clamped with low > high and panicked.
        let l = SnapshotLayout {
            obs_dim: 2,
            act_dim: 1,
            k: 2,
            latent_dim: 1,
            policy_hidden: vec![2],
            decoder: DecoderLayout::Mlp { hidden: vec![2] },
        };
        let s = l.sections();
        let mut data = vec![0.1f32; l.len()];
        data[s.b] = 1.0;
        data[s.act_low.start] = -1.0;
        data[s.act_high.start] = 1.0;
        assert!(Snapshot::new(&l, &data).is_ok());
        for (low, high) in [(-107_375_070.0, -107_375_080.0), (f32::NAN, 1.0), (-f32::MAX, f32::MAX)] {
            let mut bad = data.clone();
            bad[s.act_low.start] = low;
            bad[s.act_high.start] = high;
            assert!(matches!(Snapshot::new(&l, &bad), Err(SnapshotError::Bounds { index: 0, .. })), "{low} {high}");
        }
        for b in [0.0, -1.0, f32::INFINITY] {
            let mut bad = data.clone();
            bad[s.b] = b;
            assert!(matches!(Snapshot::new(&l, &bad), Err(SnapshotError::Bound { .. })), "{b}");
        }
    }

    use super::*;

    #[test]
    fn layouts_that_differ_say_where_in_words() {
        let a = layout();
        assert_eq!(a.differences(&a.clone(), "here", "there"), "");
        let b = SnapshotLayout { k: 4, decoder: DecoderLayout::SeluMlp { hidden: vec![400, 300] }, ..a.clone() };
        let words = a.differences(&b, "in the run", "in these options");
        assert!(words.contains("chunk length k: 2 in the run, 4 in these options"), "{words}");
        assert!(words.contains("decoder: "), "{words}");
        assert!(words.contains("MLP 400x300 (SeLU) in these options"), "{words}");
        assert!(!words.contains('{') && !words.contains("hidden:"), "no debug structs: {words}");
        assert_eq!(DecoderLayout::Identity.to_string(), "identity");
    }

    fn layout() -> SnapshotLayout {
        SnapshotLayout {
            obs_dim: 3,
            act_dim: 2,
            k: 2,
            latent_dim: 2,
            policy_hidden: vec![4],
            decoder: DecoderLayout::Mlp { hidden: vec![5] },
        }
    }

    #[test]
    fn sections_tile_the_buffer() {
        let l = layout();
        let s = l.sections();
        assert_eq!(s.policy, 0..(3 * 4 + 4 + 4 * 2 + 2));
        assert_eq!(s.decoder.start, s.policy.end);
        assert_eq!(s.decoder.len(), 2 * 5 + 5 + 5 * 4 + 4);
        assert_eq!(s.mu.start, s.decoder.end);
        assert_eq!(s.b, s.sigma.end);
        assert_eq!(s.len, s.act_high.end);
    }

    #[test]
    fn layout_id_changes_with_architecture() {
        let a = layout();
        let mut b = layout();
        b.decoder = DecoderLayout::Mlp { hidden: vec![6] };
        assert_ne!(a.layout_id(), b.layout_id());
        assert_eq!(a.layout_id(), layout().layout_id());
        let data = vec![0.0; a.len()];
        assert!(matches!(
            Snapshot::with_id(&a, b.layout_id(), &data),
            Err(SnapshotError::LayoutId { .. })
        ));
        assert!(matches!(
            Snapshot::new(&a, &data[1..]),
            Err(SnapshotError::Length { .. })
        ));
    }

    #[test]
    fn mlp_forward_matches_hand_computation() {
        // 2 → 2 → 1 with ReLU: W1 = [[1, -1], [2, 0.5]], b1 = [0, 1], W2 = [[1], [2]], b2 = [-1].
        let mlp = MlpLayout { dims: vec![2, 2, 1], activation: Activation::Relu };
        let params = [1.0, -1.0, 2.0, 0.5, 0.0, 1.0, 1.0, 2.0, -1.0];
        let input = [1.0, 1.0, -1.0, 2.0];
        let mut scratch = ForwardScratch::for_mlp(&mlp, 2);
        let mut out = [0.0; 2];
        mlp_forward(&mlp, &params, &input, 2, &mut scratch, &mut out).unwrap();
        // row 0: h = relu([3, 0.5]) → 3 + 2·0.5 − 1 = 3;  row 1: h = relu([3, 3]) → 3 + 2·3 − 1 = 8.
        assert_eq!(out, [3.0, 8.0]);

        // The same with SeLU: the input [1, -2] gives h = [-3, -1] before the activation.
        let selu_mlp = mlp.clone().with_activation(Activation::Selu);
        let input = [1.0, -2.0];
        mlp_forward(&selu_mlp, &params, &input, 1, &mut scratch, &mut out[..1]).unwrap();
        let h = |x: f64| if x > 0.0 { 1.050_700_987_355_480_5 * x } else { 1.050_700_987_355_480_5 * 1.673_263_242_354_377_2 * (x.exp() - 1.0) };
        let expected = h(-3.0) + 2.0 * h(-1.0) - 1.0; // h = [1 − 4, 1 − 1 − 1]
        assert!((f64::from(out[0]) - expected).abs() < 1e-6, "{} against {expected}", out[0]);
        assert_eq!(selu(2.0), SELU_SCALE * 2.0);
    }

    #[test]
    fn a_selu_decoder_is_its_own_architecture() {
        let relu = layout();
        let selu = SnapshotLayout { decoder: DecoderLayout::SeluMlp { hidden: vec![5] }, ..layout() };
        assert_eq!(relu.len(), selu.len(), "the same parameters");
        assert_ne!(relu.layout_id(), selu.layout_id(), "but decoded differently");
        assert_eq!(selu.decoder_mlp().unwrap().activation, Activation::Selu);
        assert_eq!(relu.decoder_mlp().unwrap().activation, Activation::Relu);
        assert_eq!(relu.policy_mlp().activation, Activation::Relu);
        assert_eq!(DecoderLayout::mlp(vec![5], Activation::Selu), selu.decoder);
    }

    #[test]
    fn decoded_chunks_stay_inside_bounds() {
        let l = layout();
        let mut data: Vec<f32> = (0..l.len()).map(|i| ((i * 37 % 11) as f32 - 5.0) * 3.0).collect();
        let s = l.sections();
        data[s.act_low.clone()].copy_from_slice(&[-1.0, -0.5]);
        data[s.act_high.clone()].copy_from_slice(&[1.0, 2.0]);
        data[s.b] = 1.0;
        let snap = Snapshot::new(&l, &data).unwrap();
        let mut scratch = ForwardScratch::new(&l, 3);
        let latent = [10.0, -10.0, 0.3, 0.2, -50.0, 50.0];
        let mut chunk = [0.0; 3 * 2 * 2];
        snap.decode(&latent, 3, &mut scratch, &mut chunk).unwrap();
        for row in chunk.chunks(2) {
            assert!((-1.0..=1.0).contains(&row[0]) && (-0.5..=2.0).contains(&row[1]));
        }
    }
}
