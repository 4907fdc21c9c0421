//! Flat weights snapshots (issue 9): the `[f32]` layout the learner publishes and the actors
//! read, and a plain-Rust forward over it.
//!
//! An actor acts at every chunk boundary with `z = π(s)` (a deterministic head plus its own
//! noise, clipped to `[-b, b]`, or a draw of a squashed Gaussian head), `c̄ = μ + σ ⊙ z` and
//! `c = D(c̄)` (or `D(s, c̄)`). Everything it needs for that is in one snapshot:
//!
//! | section | length | meaning |
//! |---|---|---|
//! | policy | its layers' parameters | latent policy MLP `obs_dim → … → latent_dim` (`2·latent_dim` for a [`PolicyHead::SquashedGaussian`]), output map of its [`PolicyHead`] |
//! | decoder | same, or 0 for [`DecoderLayout::Identity`] | decoder MLP `latent_dim` (or `obs_dim + latent_dim`, [`DecoderInput::StateLatent`]) `→ … → k·act_dim`, output `tanh` scaled to the bounds |
//! | `μ` | `latent_dim` | centre of the adaptive range |
//! | `σ` | `latent_dim` | scale of the adaptive range |
//! | `b` | 1 | half-width of the policy's output box `[-b, b]^latent_dim` |
//! | `act_low` | `act_dim` | lower action bound |
//! | `act_high` | `act_dim` | upper action bound |
//!
//! The layout describes its heads ([`SnapshotLayout`]): the policy's head and hidden layers
//! ([`PolicyLayout`], from the RL algorithm), the decoder's input and hidden layers
//! ([`DecoderLayout`], from the representation), each hidden layer with its activation (ReLU,
//! SeLU, ELU, tanh) and an optional layer norm ([`Hidden`]). The Rust actor, the Python actor
//! and the exported policy file read the same description.
//!
//! **The convention for every linear layer** (the learner's exporter and every other producer
//! follow it): for each layer in order, its weight as `[d_in, d_out]` row-major (burn's `Linear`
//! weight layout, `y = x W + b`), then its bias `[d_out]`, then, for a hidden layer with a layer
//! norm, its `γ` and `β` (`[d_out]` each). A hidden layer's output goes through its layer norm
//! and its activation; the last layer's through the section's output map.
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

/// The activation after a hidden layer of an MLP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `max(x, 0)`.
    #[default]
    Relu,
    /// `λ x` for `x > 0`, `λ α (eˣ − 1)` otherwise, with PyTorch's `λ = 1.0507009873554805`,
    /// `α = 1.6732632423543772` (DynE's action decoder).
    Selu,
    /// `x` for `x > 0`, `eˣ − 1` otherwise (PyTorch's `ELU` with `α = 1`).
    Elu,
    /// `tanh(x)`.
    Tanh,
}

/// SeLU's `λ` (PyTorch's `torch.nn.SELU`, written in full, rounded to `f32`).
#[allow(clippy::excessive_precision)]
pub const SELU_SCALE: f32 = 1.050_700_987_355_480_5;
/// SeLU's `α`.
#[allow(clippy::excessive_precision)]
pub const SELU_ALPHA: f32 = 1.673_263_242_354_377_2;
/// Layer norm's `ε` (PyTorch's and burn's default), added to the biased variance.
pub const LAYER_NORM_EPS: f32 = 1e-5;

impl Activation {
    /// Every activation, in the order the config and the docs list them.
    pub const ALL: [Activation; 4] = [Activation::Relu, Activation::Selu, Activation::Elu, Activation::Tanh];

    /// Applies the activation in place. One definition, shared by every forward that has to
    /// give the same bits (the reference forward here, the actors' batched one).
    #[inline]
    pub fn apply(self, x: &mut [f32]) {
        match self {
            Activation::Relu => x.iter_mut().for_each(|v| *v = v.max(0.0)),
            Activation::Selu => x.iter_mut().for_each(|v| *v = selu(*v)),
            Activation::Elu => x.iter_mut().for_each(|v| *v = elu(*v)),
            Activation::Tanh => x.iter_mut().for_each(|v| *v = v.tanh()),
        }
    }

    /// Its name as configs, flags, the run description and the layout id spell it.
    pub fn name(self) -> &'static str {
        match self {
            Activation::Relu => "relu",
            Activation::Selu => "selu",
            Activation::Elu => "elu",
            Activation::Tanh => "tanh",
        }
    }

    /// How the docs and the layout's words write it (`ReLU`, `SeLU`, `ELU`, `tanh`).
    fn label(self) -> &'static str {
        match self {
            Activation::Relu => "ReLU",
            Activation::Selu => "SeLU",
            Activation::Elu => "ELU",
            Activation::Tanh => "tanh",
        }
    }
}

impl std::str::FromStr for Activation {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Activation::ALL.into_iter().find(|a| a.name() == s).ok_or_else(|| {
            format!("unknown activation `{s}`: expected one of relu, selu, elu, tanh")
        })
    }
}

/// SeLU of one value (see [`Activation::Selu`]).
#[inline]
pub fn selu(x: f32) -> f32 {
    if x > 0.0 { SELU_SCALE * x } else { SELU_SCALE * (SELU_ALPHA * x.exp_m1()) }
}

/// ELU of one value (see [`Activation::Elu`]).
#[inline]
pub fn elu(x: f32) -> f32 {
    if x > 0.0 { x } else { x.exp_m1() }
}

/// Layer norm of one row in place: `(x − mean) / sqrt(var + ε) · γ + β`, with the biased
/// variance and [`LAYER_NORM_EPS`] (PyTorch's `LayerNorm`, burn's). The sums run in `f32`
/// in index order; one definition for every forward that must give the same bits.
#[inline]
pub fn layer_norm_row(x: &mut [f32], gamma: &[f32], beta: &[f32]) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let inv = 1.0 / (var + LAYER_NORM_EPS).sqrt();
    for ((v, g), b) in x.iter_mut().zip(gamma).zip(beta) {
        *v = (*v - mean) * inv * g + b;
    }
}

/// One hidden layer of an MLP: `Linear(d_in → width)`, then a layer norm if `layer_norm`
/// (learned `γ`, `β`), then `activation`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Hidden {
    pub width: usize,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub layer_norm: bool,
    #[serde(default)]
    pub activation: Activation,
}

impl Hidden {
    /// A layer of `width` with `activation` and no layer norm.
    pub fn new(width: usize, activation: Activation) -> Self {
        Self { width, layer_norm: false, activation }
    }

    /// The same layer with a layer norm before its activation.
    pub fn normed(self) -> Self {
        Self { layer_norm: true, ..self }
    }
}

/// Hidden layers of `widths`, each with `activation`, none normed.
pub fn hidden_layers(widths: &[usize], activation: Activation) -> Vec<Hidden> {
    widths.iter().map(|&w| Hidden::new(w, activation)).collect()
}

impl std::fmt::Display for Hidden {
    /// `256` (ReLU, no norm), `400:selu`, `64:ln+relu`: what `--policy-hidden` reads.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.layer_norm, self.activation) {
            (false, Activation::Relu) => write!(f, "{}", self.width),
            (false, a) => write!(f, "{}:{}", self.width, a.name()),
            (true, a) => write!(f, "{}:ln+{}", self.width, a.name()),
        }
    }
}

impl std::str::FromStr for Hidden {
    type Err = String;

    /// The spelling of [`Display`](std::fmt::Display): `256`, `400:selu`, `64:ln+relu`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (width, map) = s.split_once(':').unwrap_or((s, "relu"));
        let width: usize = width
            .trim()
            .parse()
            .map_err(|_| format!("hidden layer `{s}`: expected a width such as 256, 400:selu or 64:ln+relu"))?;
        let (layer_norm, activation) = match map.trim().strip_prefix("ln+") {
            Some(a) => (true, a),
            None => (false, map.trim()),
        };
        let activation = activation.parse::<Activation>().map_err(|e| format!("hidden layer `{s}`: {e}"))?;
        Ok(Self { width, layer_norm, activation })
    }
}

/// Hidden layers as a comma list in [`Hidden`]'s spelling (`256,256`, `400:selu,300:selu`).
pub fn hidden_list(hidden: &[Hidden]) -> String {
    hidden.iter().map(Hidden::to_string).collect::<Vec<_>>().join(",")
}

/// Parses [`hidden_list`]'s spelling; the empty string is no hidden layer.
pub fn parse_hidden_list(s: &str) -> Result<Vec<Hidden>, String> {
    if s.trim().is_empty() {
        return Ok(Vec::new());
    }
    s.split(',').map(str::parse).collect()
}

/// An MLP: `input → hidden… → output`, `hidden.len() + 1` linear layers; each hidden layer's
/// output goes through its optional layer norm and its activation; the last layer's output is
/// left to the caller's output map.
///
/// Its parameters, layer by layer: the weight `[d_in, d_out]` row-major, the bias `[d_out]`,
/// and, for a hidden layer with a layer norm, its `γ` `[d_out]` then its `β` `[d_out]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MlpLayout {
    pub input: usize,
    pub hidden: Vec<Hidden>,
    pub output: usize,
}

impl MlpLayout {
    /// `input → hidden… → output`.
    pub fn new(input: usize, hidden: Vec<Hidden>, output: usize) -> Self {
        Self { input, hidden, output }
    }

    /// `input → widths… → output`, ReLU between the layers.
    pub fn relu(input: usize, widths: &[usize], output: usize) -> Self {
        Self::new(input, hidden_layers(widths, Activation::Relu), output)
    }

    /// How many linear layers.
    pub fn n_layers(&self) -> usize {
        self.hidden.len() + 1
    }

    /// Layer `i`'s `(d_in, d_out)`.
    #[inline]
    pub fn layer(&self, i: usize) -> (usize, usize) {
        let d_in = if i == 0 { self.input } else { self.hidden[i - 1].width };
        let d_out = self.hidden.get(i).map_or(self.output, |h| h.width);
        (d_in, d_out)
    }

    /// What follows layer `i`'s linear map: `None` for the last layer.
    #[inline]
    pub fn after(&self, i: usize) -> Option<Hidden> {
        self.hidden.get(i).copied()
    }

    /// Layer `i`'s parameters: weight, bias, and `γ`, `β` when it is normed.
    #[inline]
    pub fn layer_params(&self, i: usize) -> usize {
        let (d_in, d_out) = self.layer(i);
        let norm = self.after(i).is_some_and(|h| h.layer_norm);
        d_in * d_out + d_out + if norm { 2 * d_out } else { 0 }
    }

    pub fn n_params(&self) -> usize {
        (0..self.n_layers()).map(|i| self.layer_params(i)).sum()
    }

    pub fn input_dim(&self) -> usize {
        self.input
    }

    pub fn output_dim(&self) -> usize {
        self.output
    }

    /// The hidden widths.
    pub fn widths(&self) -> Vec<usize> {
        self.hidden.iter().map(|h| h.width).collect()
    }

    fn max_width(&self) -> usize {
        self.hidden.iter().map(|h| h.width).chain([self.input, self.output]).max().unwrap_or(0)
    }
}

/// What the policy's last layer means.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyHead {
    /// `latent_dim` outputs `y`: `z = b · tanh(y)` (TD3, DDPG).
    #[default]
    Deterministic,
    /// `2 · latent_dim` outputs, the mean `m` then the raw log-std `l`: acting samples
    /// `z = b · tanh(m + exp(clamp(l, −20, 2)) · ε)`, `ε ~ N(0, 1)` per dimension; evaluation
    /// takes the mode `z = b · tanh(m)` (SAC's tanh-Gaussian, scaled by the range `b`).
    SquashedGaussian,
}

impl PolicyHead {
    /// The squashed Gaussian's log-std clamp (the official SAC's, and the PyTorch peer's).
    pub const LOG_STD_MIN: f32 = -20.0;
    pub const LOG_STD_MAX: f32 = 2.0;

    /// The policy MLP's outputs for a latent of `latent_dim`.
    pub fn outputs(self, latent_dim: usize) -> usize {
        match self {
            PolicyHead::Deterministic => latent_dim,
            PolicyHead::SquashedGaussian => 2 * latent_dim,
        }
    }

    /// Whether acting samples the head (so that the actor adds no exploration noise of its own).
    pub fn is_stochastic(self) -> bool {
        self == PolicyHead::SquashedGaussian
    }

    /// Its name as the run description and the policy file spell it.
    pub fn name(self) -> &'static str {
        match self {
            PolicyHead::Deterministic => "deterministic",
            PolicyHead::SquashedGaussian => "squashed_gaussian",
        }
    }

    /// The layout id's canonical text of the head's output map.
    fn id_text(self) -> String {
        match self {
            PolicyHead::Deterministic => "b_tanh".into(),
            PolicyHead::SquashedGaussian => {
                format!("gaussian_mean,log_std_clamp({},{})-b_tanh", Self::LOG_STD_MIN, Self::LOG_STD_MAX)
            }
        }
    }
}

impl std::str::FromStr for PolicyHead {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "deterministic" => Ok(PolicyHead::Deterministic),
            "squashed_gaussian" => Ok(PolicyHead::SquashedGaussian),
            other => Err(format!("unknown policy head `{other}`: expected deterministic or squashed_gaussian")),
        }
    }
}

/// One draw of the squashed Gaussian head: `b · tanh(m + exp(clamp(l)) · ε)`. One definition
/// for the reference forward and the actors'.
#[inline]
pub fn gaussian_draw(mean: f32, raw_log_std: f32, eps: f32, b: f32) -> f32 {
    let log_std = raw_log_std.clamp(PolicyHead::LOG_STD_MIN, PolicyHead::LOG_STD_MAX);
    b * (mean + log_std.exp() * eps).tanh()
}

/// The latent policy `π_ω`: its hidden layers and its head. Built by the RL algorithm.
#[derive(Debug, Clone, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct PolicyLayout {
    #[serde(default)]
    pub head: PolicyHead,
    pub hidden: Vec<Hidden>,
}

impl PolicyLayout {
    /// A deterministic `b·tanh` policy with ReLU hidden layers of `widths` (TD3's).
    pub fn deterministic(widths: &[usize]) -> Self {
        Self { head: PolicyHead::Deterministic, hidden: hidden_layers(widths, Activation::Relu) }
    }

    /// The same hidden layers under another head.
    pub fn with_head(self, head: PolicyHead) -> Self {
        Self { head, ..self }
    }
}

impl std::fmt::Display for PolicyLayout {
    /// `MLP 256x256 (ReLU)`, `MLP 256x256 (ReLU), squashed Gaussian`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "MLP {}", hidden_words(&self.hidden))?;
        if self.head == PolicyHead::SquashedGaussian {
            f.write_str(", squashed Gaussian")?;
        }
        Ok(())
    }
}

/// What a decoder reads besides the latent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecoderInput {
    /// `c̄` alone (ACR, DynE).
    #[default]
    Latent,
    /// `[s_t, c̄]`: the chunk's start state, then the latent (a state-conditioned decoder, as
    /// PLAS's and the CVAE's).
    StateLatent,
}

impl DecoderInput {
    pub fn name(self) -> &'static str {
        match self {
            DecoderInput::Latent => "latent",
            DecoderInput::StateLatent => "state_latent",
        }
    }
}

impl std::str::FromStr for DecoderInput {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "latent" => Ok(DecoderInput::Latent),
            "state_latent" => Ok(DecoderInput::StateLatent),
            other => Err(format!("unknown decoder input `{other}`: expected latent or state_latent")),
        }
    }
}

/// How an actor turns a latent chunk `c̄` into an action chunk. Built by the representation.
#[derive(Debug, Clone, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DecoderLayout {
    /// No decoder: `latent_dim = k · act_dim`, `c = clamp(c̄, low, high)` per action (plain TD3
    /// with `k = 1`; TD3 over raw `k`-step chunks otherwise).
    Identity,
    /// `D_ψ`: MLP `input → hidden… → k·act_dim`, output `mid + half ⊙ tanh(·)`, where `input`
    /// is `c̄` or `[s_t, c̄]` ([`DecoderInput`]).
    Mlp {
        #[serde(default)]
        input: DecoderInput,
        hidden: Vec<Hidden>,
    },
}

impl DecoderLayout {
    /// An MLP decoder of the latent alone, hidden layers of `widths` with `activation`.
    pub fn mlp(widths: &[usize], activation: Activation) -> Self {
        DecoderLayout::Mlp { input: DecoderInput::Latent, hidden: hidden_layers(widths, activation) }
    }

    /// The hidden layers of an MLP decoder; `None` for the identity.
    pub fn hidden(&self) -> Option<&[Hidden]> {
        match self {
            DecoderLayout::Identity => None,
            DecoderLayout::Mlp { hidden, .. } => Some(hidden),
        }
    }

    /// Whether the decoder reads the chunk's start state.
    pub fn reads_state(&self) -> bool {
        matches!(self, DecoderLayout::Mlp { input: DecoderInput::StateLatent, .. })
    }
}

impl std::fmt::Display for DecoderLayout {
    /// `identity`, `MLP 256x256 (ReLU)`, `MLP 400x300 (SeLU)`, `MLP 256 (ReLU) of state and latent`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DecoderLayout::Identity => f.write_str("identity"),
            DecoderLayout::Mlp { input, hidden } => {
                write!(f, "MLP {}", hidden_words(hidden))?;
                if *input == DecoderInput::StateLatent {
                    f.write_str(" of state and latent")?;
                }
                Ok(())
            }
        }
    }
}

/// Hidden layers in words: `256x256 (ReLU)`, `400x300 (SeLU)`, `none`, or layer by layer
/// (`64 (layer norm, ReLU) x 64 (tanh)`) when they differ.
fn hidden_words(hidden: &[Hidden]) -> String {
    if hidden.is_empty() {
        return "none".into();
    }
    let first = hidden[0];
    let uniform = hidden.iter().all(|h| h.activation == first.activation && h.layer_norm == first.layer_norm);
    let map = |h: &Hidden| match h.layer_norm {
        false => h.activation.label().to_string(),
        true => format!("layer norm, {}", h.activation.label()),
    };
    if uniform {
        let widths = hidden.iter().map(|h| h.width.to_string()).collect::<Vec<_>>().join("x");
        format!("{widths} ({})", map(&first))
    } else {
        hidden.iter().map(|h| format!("{} ({})", h.width, map(h))).collect::<Vec<_>>().join(" x ")
    }
}

/// The layout id's canonical text of hidden layers: `[256, 256]-relu` when every layer has one
/// activation and no norm (the text of the first layouts, so their ids stay), else layer by
/// layer in [`Hidden`]'s spelling (`[64:ln+relu, 64:tanh]`).
fn hidden_id_text(hidden: &[Hidden]) -> String {
    let first = hidden.first().map_or(Activation::Relu, |h| h.activation);
    if hidden.iter().all(|h| !h.layer_norm && h.activation == first) {
        let widths: Vec<usize> = hidden.iter().map(|h| h.width).collect();
        format!("{widths:?}-{}", first.name())
    } else {
        format!("[{}]", hidden.iter().map(Hidden::to_string).collect::<Vec<_>>().join(", "))
    }
}

/// The architecture a snapshot was built for: the policy (from the RL algorithm) and the
/// decoder (from the representation) over the run's sizes.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SnapshotLayout {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Chunk length `k`.
    pub k: usize,
    pub latent_dim: usize,
    /// The latent policy `π_ω` (TD3's default: deterministic, ReLU `[256, 256]`).
    pub policy: PolicyLayout,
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
        field("policy", self.policy.to_string(), other.policy.to_string());
        field("decoder", self.decoder.to_string(), other.decoder.to_string());
        out.join("; ")
    }

    /// Checks that no dimension is zero (an identity decoder also needs `latent_dim = k ·
    /// act_dim`).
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
        if self.policy.hidden.iter().any(|h| h.width == 0) {
            return Err(SnapshotError::ZeroDim { field: "policy.hidden" });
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
            DecoderLayout::Mlp { hidden, .. } => {
                if hidden.iter().any(|h| h.width == 0) {
                    return Err(SnapshotError::ZeroDim {
                        field: "decoder.hidden",
                    });
                }
            }
        }
        Ok(())
    }

    /// The policy MLP: `obs_dim → hidden… → latent_dim` (twice that for a Gaussian head).
    pub fn policy_mlp(&self) -> MlpLayout {
        MlpLayout::new(self.obs_dim, self.policy.hidden.clone(), self.policy.head.outputs(self.latent_dim))
    }

    /// The decoder's input width: `latent_dim`, or `obs_dim + latent_dim` when it reads the state.
    pub fn decoder_input_dim(&self) -> usize {
        if self.decoder.reads_state() { self.obs_dim + self.latent_dim } else { self.latent_dim }
    }

    /// `None` for the identity decoder.
    pub fn decoder_mlp(&self) -> Option<MlpLayout> {
        let hidden = self.decoder.hidden()?;
        Some(MlpLayout::new(self.decoder_input_dim(), hidden.to_vec(), self.k * self.act_dim))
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

    /// A stable hash of the architecture: FNV-1a 64 over a canonical description (format
    /// version, dims, hidden layers, head, decoder input, output maps). The layouts of the
    /// first format (deterministic head, one activation per network, no norm, a latent-only
    /// decoder) keep the text, and so the id, they had.
    pub fn layout_id(&self) -> u64 {
        let decoder = match &self.decoder {
            DecoderLayout::Identity => "identity".to_string(),
            DecoderLayout::Mlp { input, hidden } => {
                let input = match input {
                    DecoderInput::Latent => "",
                    DecoderInput::StateLatent => "(state+latent)",
                };
                format!("mlp{input}{}-tanh_bounds", hidden_id_text(hidden))
            }
        };
        let text = format!(
            "acr-snapshot-v1;wlayout=in_out_rowmajor+bias;obs={};act={};k={};latent={};\
             policy={}-{};decoder={};tail=mu,sigma,b,act_low,act_high",
            self.obs_dim,
            self.act_dim,
            self.k,
            self.latent_dim,
            hidden_id_text(&self.policy.hidden),
            self.policy.head.id_text(),
            decoder
        );
        fnv1a64(text.as_bytes())
    }

    fn max_width(&self) -> usize {
        let p = self.policy_mlp().max_width();
        let d = self.decoder_mlp().map_or(0, |m| m.max_width());
        p.max(d)
    }
}

/// Two ping-pong activation buffers, sized once for `max_rows` rows of the widest layer, and
/// the rows of the policy's head and of a state-reading decoder's input.
#[derive(Debug, Clone)]
pub struct ForwardScratch {
    a: Vec<f32>,
    b: Vec<f32>,
    /// The policy MLP's outputs before the head's map. // [max_rows, head outputs]
    head: Vec<f32>,
    /// `[s_t, c̄]` rows of a decoder that reads the state. // [max_rows, obs_dim + latent_dim]
    joined: Vec<f32>,
    max_rows: usize,
    width: usize,
}

impl ForwardScratch {
    pub fn new(layout: &SnapshotLayout, max_rows: usize) -> Self {
        let width = layout.max_width();
        let joined = if layout.decoder.reads_state() { layout.decoder_input_dim() } else { 0 };
        Self {
            a: vec![0.0; width * max_rows],
            b: vec![0.0; width * max_rows],
            head: vec![0.0; layout.policy.head.outputs(layout.latent_dim) * max_rows],
            joined: vec![0.0; joined * max_rows],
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
            head: Vec::new(),
            joined: Vec::new(),
            max_rows,
            width,
        }
    }
}

/// Runs one MLP stored in the layer convention above over `rows` input rows; writes the last
/// layer's *pre-activation* output into `out` (`[rows, d_L]`). Each hidden layer's output goes
/// through its layer norm ([`layer_norm_row`]) if it has one, then its activation.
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
    let n_layers = mlp.n_layers();
    let mut offset = 0;
    let (mut cur, mut next) = (&mut scratch.a, &mut scratch.b);
    cur[..input.len()].copy_from_slice(input);
    for layer in 0..n_layers {
        let (d_in, d_out) = mlp.layer(layer);
        let weight = &params[offset..offset + d_in * d_out]; // [d_in, d_out]
        let bias = &params[offset + d_in * d_out..offset + d_in * d_out + d_out]; // [d_out]
        let after = mlp.after(layer);
        let norm_at = offset + d_in * d_out + d_out;
        offset += mlp.layer_params(layer);
        for r in 0..rows {
            let x = &cur[r * d_in..(r + 1) * d_in];
            let y: &mut [f32] = match after {
                None => &mut out[r * d_out..(r + 1) * d_out],
                Some(_) => &mut next[r * d_out..(r + 1) * d_out],
            };
            y.copy_from_slice(bias);
            // y = x W + b, accumulated row by row of W so the inner loop is contiguous.
            for (i, &xi) in x.iter().enumerate() {
                let w_row = &weight[i * d_out..(i + 1) * d_out];
                for (yj, &wij) in y.iter_mut().zip(w_row) {
                    *yj += xi * wij;
                }
            }
            if let Some(h) = after {
                if h.layer_norm {
                    let (gamma, beta) = (&params[norm_at..norm_at + d_out], &params[norm_at + d_out..norm_at + 2 * d_out]);
                    layer_norm_row(y, gamma, beta);
                }
                h.activation.apply(y);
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

    /// `z` for `rows` states with the policy's mode: `z = b · tanh(π(s))` for a deterministic
    /// head, `b · tanh(m)` (the mean) for a squashed Gaussian one; what evaluation acts with.
    /// `obs: [rows, obs_dim]`, `z: [rows, latent_dim]`.
    pub fn policy(
        &self,
        obs: &[f32],
        rows: usize,
        scratch: &mut ForwardScratch,
        z: &mut [f32],
    ) -> Result<(), SnapshotError> {
        self.policy_sample(obs, None, rows, scratch, z)
    }

    /// `z` for `rows` states, drawn from a squashed Gaussian head with the standard normal
    /// draws `eps` (`[rows, latent_dim]`, see [`gaussian_draw`]); with `eps = None`, or for a
    /// deterministic head (which ignores `eps`), the mode as [`Snapshot::policy`].
    pub fn policy_sample(
        &self,
        obs: &[f32],
        eps: Option<&[f32]>,
        rows: usize,
        scratch: &mut ForwardScratch,
        z: &mut [f32],
    ) -> Result<(), SnapshotError> {
        let s = self.layout.sections();
        let l = self.layout.latent_dim;
        check_len("policy output", z.len(), rows * l)?;
        let b = self.data[s.b];
        match self.layout.policy.head {
            PolicyHead::Deterministic => {
                mlp_forward(&self.layout.policy_mlp(), &self.data[s.policy], obs, rows, scratch, z)?;
                for v in z.iter_mut() {
                    *v = b * v.tanh();
                }
            }
            PolicyHead::SquashedGaussian => {
                if let Some(eps) = eps {
                    check_len("policy noise", eps.len(), rows * l)?;
                }
                let mut head = std::mem::take(&mut scratch.head);
                if head.len() < rows * 2 * l {
                    scratch.head = head;
                    return Err(SnapshotError::ScratchTooSmall { capacity: scratch.max_rows, rows });
                }
                let result = mlp_forward(&self.layout.policy_mlp(), &self.data[s.policy], obs, rows, scratch, &mut head[..rows * 2 * l]);
                if result.is_ok() {
                    for r in 0..rows {
                        let (mean, log_std) = head[r * 2 * l..(r + 1) * 2 * l].split_at(l);
                        for j in 0..l {
                            z[r * l + j] = match eps {
                                Some(eps) => gaussian_draw(mean[j], log_std[j], eps[r * l + j], b),
                                None => b * mean[j].tanh(),
                            };
                        }
                    }
                }
                scratch.head = head;
                result?;
            }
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

    /// `c = D(c̄)` for `rows` latents, of the chunks' start states `obs` when the decoder reads
    /// them (ignored otherwise). `obs: [rows, obs_dim]`, `latent: [rows, latent_dim]`, `chunk:
    /// [rows, k, act_dim]`. Every output lies inside `[act_low, act_high]`.
    pub fn decode(
        &self,
        obs: &[f32],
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
            Some(mlp) if self.layout.decoder.reads_state() => {
                let (o, l) = (self.layout.obs_dim, self.layout.latent_dim);
                check_len("decoder state input", obs.len(), rows * o)?;
                check_len("decoder input", latent.len(), rows * l)?;
                let mut joined = std::mem::take(&mut scratch.joined);
                if joined.len() < rows * (o + l) {
                    scratch.joined = joined;
                    return Err(SnapshotError::ScratchTooSmall { capacity: scratch.max_rows, rows });
                }
                join_rows(obs, latent, rows, &mut joined[..rows * (o + l)]);
                let result = mlp_forward(&mlp, &self.data[s.decoder], &joined[..rows * (o + l)], rows, scratch, chunk);
                scratch.joined = joined;
                result?;
                squash_to_bounds(chunk, low, high);
            }
            Some(mlp) => {
                mlp_forward(&mlp, &self.data[s.decoder], latent, rows, scratch, chunk)?;
                squash_to_bounds(chunk, low, high);
            }
        }
        Ok(())
    }
}

/// `[s, c̄]` rows: `out[r] = [a[r], b[r]]` for `a: [rows, d_a]`, `b: [rows, d_b]` (a
/// state-reading decoder's input).
pub fn join_rows(a: &[f32], b: &[f32], rows: usize, out: &mut [f32]) {
    let (da, db) = (a.len() / rows.max(1), b.len() / rows.max(1));
    for r in 0..rows {
        let row = &mut out[r * (da + db)..(r + 1) * (da + db)];
        row[..da].copy_from_slice(&a[r * da..(r + 1) * da]);
        row[da..].copy_from_slice(&b[r * db..(r + 1) * db]);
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
            policy: PolicyLayout::deterministic(&[2]),
            decoder: DecoderLayout::mlp(&[2], Activation::Relu),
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
        let b = SnapshotLayout { k: 4, decoder: DecoderLayout::mlp(&[400, 300], Activation::Selu), ..a.clone() };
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
            policy: PolicyLayout::deterministic(&[4]),
            decoder: DecoderLayout::mlp(&[5], Activation::Relu),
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
        b.decoder = DecoderLayout::mlp(&[6], Activation::Relu);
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
        let mlp = MlpLayout::relu(2, &[2], 1);
        let params = [1.0, -1.0, 2.0, 0.5, 0.0, 1.0, 1.0, 2.0, -1.0];
        let input = [1.0, 1.0, -1.0, 2.0];
        let mut scratch = ForwardScratch::for_mlp(&mlp, 2);
        let mut out = [0.0; 2];
        mlp_forward(&mlp, &params, &input, 2, &mut scratch, &mut out).unwrap();
        // row 0: h = relu([3, 0.5]) → 3 + 2·0.5 − 1 = 3;  row 1: h = relu([3, 3]) → 3 + 2·3 − 1 = 8.
        assert_eq!(out, [3.0, 8.0]);

        // The same with SeLU: the input [1, -2] gives h = [-3, -1] before the activation.
        let selu_mlp = MlpLayout::new(2, hidden_layers(&[2], Activation::Selu), 1);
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
        let selu = SnapshotLayout { decoder: DecoderLayout::mlp(&[5], Activation::Selu), ..layout() };
        assert_eq!(relu.len(), selu.len(), "the same parameters");
        assert_ne!(relu.layout_id(), selu.layout_id(), "but decoded differently");
        assert_eq!(selu.decoder_mlp().unwrap().hidden[0].activation, Activation::Selu);
        assert_eq!(relu.decoder_mlp().unwrap().hidden[0].activation, Activation::Relu);
        assert_eq!(relu.policy_mlp().hidden[0].activation, Activation::Relu);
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
        snap.decode(&[], &latent, 3, &mut scratch, &mut chunk).unwrap();
        for row in chunk.chunks(2) {
            assert!((-1.0..=1.0).contains(&row[0]) && (-0.5..=2.0).contains(&row[1]));
        }
    }

    /// The text every layout id hashed before the layout described its heads.
    fn first_format_id(l: &SnapshotLayout, policy: &[usize], decoder: Option<(&[usize], &str)>) -> u64 {
        let decoder = match decoder {
            None => "identity".to_string(),
            Some((hidden, activation)) => format!("mlp{hidden:?}-{activation}-tanh_bounds"),
        };
        let text = format!(
            "acr-snapshot-v1;wlayout=in_out_rowmajor+bias;obs={};act={};k={};latent={};\
             policy={:?}-relu-b_tanh;decoder={};tail=mu,sigma,b,act_low,act_high",
            l.obs_dim, l.act_dim, l.k, l.latent_dim, policy, decoder
        );
        fnv1a64(text.as_bytes())
    }

    #[test]
    fn layouts_of_the_first_format_keep_their_ids() {
        let acr = SnapshotLayout { policy: PolicyLayout::deterministic(&[256, 256]), decoder: DecoderLayout::mlp(&[256, 256], Activation::Relu), ..layout() };
        assert_eq!(acr.layout_id(), first_format_id(&acr, &[256, 256], Some((&[256, 256], "relu"))));
        let dyne = SnapshotLayout { decoder: DecoderLayout::mlp(&[400, 300], Activation::Selu), ..acr.clone() };
        assert_eq!(dyne.layout_id(), first_format_id(&dyne, &[256, 256], Some((&[400, 300], "selu"))));
        let identity = SnapshotLayout { k: 1, latent_dim: 2, decoder: DecoderLayout::Identity, ..acr.clone() };
        assert_eq!(identity.layout_id(), first_format_id(&identity, &[256, 256], None));
    }

    #[test]
    fn heads_norms_activations_and_a_state_input_are_each_their_own_architecture() {
        let base = layout();
        let variants = [
            SnapshotLayout { policy: base.policy.clone().with_head(PolicyHead::SquashedGaussian), ..base.clone() },
            SnapshotLayout { policy: PolicyLayout { head: PolicyHead::Deterministic, hidden: vec![Hidden::new(4, Activation::Relu).normed()] }, ..base.clone() },
            SnapshotLayout { policy: PolicyLayout { head: PolicyHead::Deterministic, hidden: vec![Hidden::new(4, Activation::Tanh)] }, ..base.clone() },
            SnapshotLayout { decoder: DecoderLayout::mlp(&[5], Activation::Elu), ..base.clone() },
            SnapshotLayout { decoder: DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden: hidden_layers(&[5], Activation::Relu) }, ..base.clone() },
        ];
        let mut ids = vec![base.layout_id()];
        for v in &variants {
            v.validate().unwrap();
            assert!(!ids.contains(&v.layout_id()), "{v:?}");
            ids.push(v.layout_id());
            assert!(!base.differences(v, "here", "there").is_empty());
        }
        // A Gaussian head doubles the last layer; a norm adds γ and β; a state input widens the
        // decoder's first layer.
        assert_eq!(variants[0].sections().policy.len(), base.sections().policy.len() + 4 * 2 + 2);
        assert_eq!(variants[1].sections().policy.len(), base.sections().policy.len() + 2 * 4);
        assert_eq!(variants[4].sections().decoder.len(), base.sections().decoder.len() + 3 * 5);
        assert_eq!(base.differences(&variants[0], "here", "there"), "policy: MLP 4 (ReLU) here, MLP 4 (ReLU), squashed Gaussian there");
        assert!(base.differences(&variants[4], "a", "b").ends_with("MLP 5 (ReLU) of state and latent b"));
    }

    #[test]
    fn hidden_layers_read_back_what_they_print() {
        let hidden = vec![Hidden::new(256, Activation::Relu), Hidden::new(400, Activation::Selu), Hidden::new(64, Activation::Tanh).normed()];
        assert_eq!(hidden_list(&hidden), "256,400:selu,64:ln+tanh");
        assert_eq!(parse_hidden_list("256,400:selu,64:ln+tanh").unwrap(), hidden);
        assert_eq!(parse_hidden_list("").unwrap(), vec![]);
        let err = parse_hidden_list("256,64:swish").unwrap_err();
        assert!(err.contains("64:swish") && err.contains("relu, selu, elu, tanh"), "{err}");
        assert!(parse_hidden_list("wide").unwrap_err().contains("expected a width"));
    }

    #[test]
    fn a_layout_goes_through_json_and_back() {
        let l = SnapshotLayout {
            policy: PolicyLayout { head: PolicyHead::SquashedGaussian, hidden: vec![Hidden::new(8, Activation::Elu).normed()] },
            decoder: DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden: hidden_layers(&[6, 5], Activation::Selu) },
            ..layout()
        };
        let text = serde_json::to_string(&l).unwrap();
        assert!(text.contains(r#""head":"squashed_gaussian""#) && text.contains(r#""kind":"mlp""#), "{text}");
        assert_eq!(serde_json::from_str::<SnapshotLayout>(&text).unwrap(), l);
        let identity = SnapshotLayout { decoder: DecoderLayout::Identity, latent_dim: 4, ..layout() };
        assert_eq!(serde_json::from_str::<SnapshotLayout>(&serde_json::to_string(&identity).unwrap()).unwrap(), identity);
    }

    #[test]
    fn layer_norm_and_the_other_activations_match_hand_computation() {
        let mut x = [1.0f32, 2.0, 3.0, 6.0];
        layer_norm_row(&mut x, &[1.0, 2.0, 1.0, 1.0], &[0.0, 0.0, 0.5, 0.0]);
        // mean 3, biased variance (4 + 1 + 0 + 9) / 4 = 3.5.
        let inv = 1.0 / (3.5f64 + 1e-5).sqrt();
        let expected = [-2.0 * inv, -1.0 * inv * 2.0, 0.5, 3.0 * inv];
        for (a, e) in x.iter().zip(expected) {
            assert!((f64::from(*a) - e).abs() < 1e-6, "{x:?} against {expected:?}");
        }
        assert_eq!(elu(2.0), 2.0);
        assert!((elu(-1.0) - (-0.632_120_56)).abs() < 1e-7);
        let mut t = [0.5f32, -3.0];
        Activation::Tanh.apply(&mut t);
        assert_eq!(t, [0.5f32.tanh(), (-3.0f32).tanh()]);
        assert_eq!("elu".parse::<Activation>().unwrap(), Activation::Elu);

        // A normed hidden layer inside the forward: 2 → 2 (layer norm, ReLU) → 1.
        let mlp = MlpLayout::new(2, vec![Hidden::new(2, Activation::Relu).normed()], 1);
        // W1 = [[1, 0], [0, 1]], b1 = [0, 0], γ = [1, 1], β = [0, 0.5]; W2 = [[1], [1]], b2 = [0].
        let params = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.5, 1.0, 1.0, 0.0];
        assert_eq!(mlp.n_params(), params.len());
        let mut scratch = ForwardScratch::for_mlp(&mlp, 1);
        let mut out = [0.0];
        mlp_forward(&mlp, &params, &[3.0, 1.0], 1, &mut scratch, &mut out).unwrap();
        // h = [3, 1] → normed [1, −1]·(1/sqrt(1 + ε)) + [0, 0.5] → ReLU [≈1, 0] → 1.
        let h0 = 1.0 / (1.0f64 + 1e-5).sqrt();
        let h1 = (0.5 - h0).max(0.0);
        assert!((f64::from(out[0]) - (h0 + h1)).abs() < 1e-6, "{out:?}");
    }

    #[test]
    fn a_gaussian_head_acts_with_its_mean_and_samples_with_its_std() {
        let l = SnapshotLayout { policy: PolicyLayout::deterministic(&[]).with_head(PolicyHead::SquashedGaussian), ..layout() };
        // obs 3 → 4 outputs (mean 2, log-std 2): W = 0, biases [0.5, -0.25, ln 0.5, 9] (clamped to 2).
        let mut data = vec![0.0f32; l.len()];
        let s = l.sections();
        let bias = s.policy.start + 3 * 4;
        data[bias..bias + 4].copy_from_slice(&[0.5, -0.25, 0.5f32.ln(), 9.0]);
        data[s.b] = 2.0;
        data[s.sigma.clone()].copy_from_slice(&[1.0, 1.0]);
        data[s.act_low.clone()].copy_from_slice(&[-1.0, -1.0]);
        data[s.act_high.clone()].copy_from_slice(&[1.0, 1.0]);
        let snap = Snapshot::new(&l, &data).unwrap();
        let mut scratch = ForwardScratch::new(&l, 2);
        let obs = [0.1, 0.2, 0.3, -1.0, 0.0, 4.0];
        let mut z = [0.0; 4];
        snap.policy(&obs, 2, &mut scratch, &mut z).unwrap();
        let mode = [2.0 * 0.5f32.tanh(), 2.0 * (-0.25f32).tanh()];
        assert_eq!(z, [mode[0], mode[1], mode[0], mode[1]]);
        let eps = [1.0, 1.0, -2.0, 0.0];
        snap.policy_sample(&obs, Some(&eps), 2, &mut scratch, &mut z).unwrap();
        let draw = |m: f32, ls: f32, e: f32| 2.0 * (m + ls.exp() * e).tanh();
        assert_eq!(z, [draw(0.5, 0.5f32.ln(), 1.0), draw(-0.25, 2.0, 1.0), draw(0.5, 0.5f32.ln(), -2.0), mode[1]]);
        assert!(snap.policy_sample(&obs, Some(&eps[..3]), 2, &mut scratch, &mut z).is_err(), "noise of the wrong length");
    }

    #[test]
    fn a_state_reading_decoder_reads_the_state_first() {
        let l = SnapshotLayout { decoder: DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden: vec![] }, ..layout() };
        assert_eq!(l.decoder_mlp().unwrap().input_dim(), 3 + 2);
        // One linear layer [5, 4]: output j = x_j (state 0..3, then latent 3..5 onto outputs 3 and 0).
        let mut data = vec![0.0f32; l.len()];
        let s = l.sections();
        let w = s.decoder.start;
        for (i, j) in [(0, 0), (1, 1), (2, 2), (3, 3), (4, 0)] {
            data[w + i * 4 + j] = 1.0;
        }
        data[s.b] = 1.0;
        data[s.act_low.clone()].copy_from_slice(&[-1.0, -1.0]);
        data[s.act_high.clone()].copy_from_slice(&[1.0, 1.0]);
        let snap = Snapshot::new(&l, &data).unwrap();
        let mut scratch = ForwardScratch::new(&l, 1);
        let mut chunk = [0.0; 4];
        snap.decode(&[0.1, 0.2, 0.3], &[0.4, 0.5], 1, &mut scratch, &mut chunk).unwrap();
        let expected = [(0.1f32 + 0.5).tanh(), 0.2f32.tanh(), 0.3f32.tanh(), 0.4f32.tanh()];
        for (a, e) in chunk.iter().zip(expected) {
            assert!((a - e).abs() < 1e-6, "{chunk:?} against {expected:?}");
        }
        assert!(snap.decode(&[], &[0.4, 0.5], 1, &mut scratch, &mut chunk).is_err(), "the state is required");
    }
}
