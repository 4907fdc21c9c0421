//! The exported policy (issue 18): a weights snapshot as a safetensors file that leaves the
//! system. `learner export` writes it; `actor --policy FILE` (and so `learner eval`) and the
//! Python module `python/acr_actor/acr_policy.py` (numpy + safetensors) read it and compute the same
//! actions.
//!
//! ## The file
//! A safetensors file, every tensor `F32`, row-major:
//!
//! | tensor | shape | meaning |
//! |---|---|---|
//! | `policy.{i}.weight`, `policy.{i}.bias` | `[d_in, d_out]`, `[d_out]` | layer `i` of `π_ω` (`y = x W + b`; each hidden layer's activation after it, the head's output map after the last) |
//! | `policy.{i}.norm.weight`, `policy.{i}.norm.bias` | `[d_out]` | `γ`, `β` of hidden layer `i`'s layer norm, where it has one |
//! | `decoder.{i}.…` | same | layer `i` of `D_ψ` (`mid + half·tanh` after the last); absent for the identity decoder |
//! | `mu`, `sigma` | `[latent_dim]` | the adaptive range: `c̄ = μ + σ ⊙ z` |
//! | `b` | `[1]` | the policy's output box `[-b, b]^latent_dim` |
//! | `act_low`, `act_high` | `[act_dim]` | the action bounds |
//! | anything else (`encoder.…`, `critic1.…`, …) | any | carried along, not needed to act |
//!
//! and string metadata: `format` = `acr-policy`, `format_version` = `1`, `obs_dim`, `act_dim`,
//! `k`, `latent_dim`, `policy_hidden` (`256,256`; a layer other than ReLU as `400:selu`, one
//! with a layer norm as `64:ln+relu`), `policy_head` (`deterministic` or `squashed_gaussian`),
//! `decoder` (`mlp` or `identity`), `decoder_hidden` (the same spelling, empty for the
//! identity), `decoder_input` (`latent` or `state_latent`), `layout_id` (the snapshot's, as
//! `0x` and 16 hex digits), plus whatever the writer adds (the learner: task, representation,
//! counters, versions). A file written before `policy_head` and `decoder_input` existed (and
//! its `decoder = selu_mlp`) is read as what it was: a deterministic head, a latent-only
//! decoder (with SeLU).
//!
//! Acting, for one state `s` (what [`Snapshot::policy`], [`Snapshot::latent_from_z`] and
//! [`Snapshot::decode`] do): `z` the policy's mode (`b·tanh(π(s))`, or `b·tanh(m)` for a
//! squashed Gaussian head), `c̄ = μ + σ ⊙ z`, `c = D(c̄)` (or `D(s, c̄)`) reshaped to
//! `[k, act_dim]` and run open-loop (no exploration noise).
//!
//! Reading checks everything before returning: the format and version, every dimension, every
//! tensor's presence, dtype and shape against the layout the metadata describe, and the layout
//! id; each error names what was wrong.

use std::collections::{BTreeMap, HashMap};

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::snapshot::{
    Activation, DecoderInput, DecoderLayout, Hidden, MlpLayout, PolicyHead, PolicyLayout, SnapshotError, SnapshotLayout,
    hidden_list, parse_hidden_list,
};

/// The `format` metadata value.
pub const FORMAT: &str = "acr-policy";
/// The `format_version` this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// What can go wrong reading or writing a policy file; `what` names the file.
#[derive(Debug, thiserror::Error)]
pub enum PolicyFileError {
    #[error("{what}: not a safetensors file: {source}")]
    Safetensors {
        what: String,
        #[source]
        source: safetensors::SafeTensorError,
    },
    #[error("{what}: metadata `{key}` is missing (is this a file of `learner export`?)")]
    MissingMeta { what: String, key: &'static str },
    #[error("{what}: metadata `{key}` = {value:?}: {problem}")]
    BadMeta {
        what: String,
        key: &'static str,
        value: String,
        problem: String,
    },
    #[error("{what}: tensor `{name}` is missing")]
    MissingTensor { what: String, name: String },
    #[error("{what}: tensor `{name}` has dtype {dtype:?} and shape {shape:?}, expected F32 {expected:?}")]
    BadTensor {
        what: String,
        name: String,
        dtype: Dtype,
        shape: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error("{what}: {source}")]
    Layout {
        what: String,
        #[source]
        source: SnapshotError,
    },
    #[error("{what}: extra tensor `{name}`: {problem}")]
    BadExtra {
        what: String,
        name: String,
        problem: String,
    },
}

/// A tensor carried along beside the snapshot (encoder, critics): a name, a shape and its
/// values, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// An exported policy in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyFile {
    pub layout: SnapshotLayout,
    /// The flat snapshot, `layout.len()` floats (see [`crate::snapshot`]).
    pub values: Vec<f32>,
    /// Metadata beyond the layout's own keys (task, representation, counters, …).
    pub meta: BTreeMap<String, String>,
    /// Tensors carried along, not needed to act.
    pub extra: Vec<NamedTensor>,
}

/// The metadata keys the layout is written under (the writer's own keys may not reuse them).
const LAYOUT_KEYS: [&str; 12] = [
    "format",
    "format_version",
    "obs_dim",
    "act_dim",
    "k",
    "latent_dim",
    "policy_hidden",
    "policy_head",
    "decoder",
    "decoder_hidden",
    "decoder_input",
    "layout_id",
];

/// The snapshot's tensors in file order: `(name, shape, range in the flat buffer)`.
fn snapshot_tensors(layout: &SnapshotLayout) -> Vec<(String, Vec<usize>, std::ops::Range<usize>)> {
    let s = layout.sections();
    let mut out = Vec::new();
    let mut mlp = |prefix: &str, mlp: &MlpLayout, start: usize| {
        let mut offset = start;
        for i in 0..mlp.n_layers() {
            let (d_in, d_out) = mlp.layer(i);
            out.push((format!("{prefix}.{i}.weight"), vec![d_in, d_out], offset..offset + d_in * d_out));
            offset += d_in * d_out;
            out.push((format!("{prefix}.{i}.bias"), vec![d_out], offset..offset + d_out));
            offset += d_out;
            if mlp.after(i).is_some_and(|h| h.layer_norm) {
                out.push((format!("{prefix}.{i}.norm.weight"), vec![d_out], offset..offset + d_out));
                offset += d_out;
                out.push((format!("{prefix}.{i}.norm.bias"), vec![d_out], offset..offset + d_out));
                offset += d_out;
            }
        }
    };
    mlp("policy", &layout.policy_mlp(), s.policy.start);
    if let Some(d) = layout.decoder_mlp() {
        mlp("decoder", &d, s.decoder.start);
    }
    out.push(("mu".into(), vec![layout.latent_dim], s.mu));
    out.push(("sigma".into(), vec![layout.latent_dim], s.sigma));
    out.push(("b".into(), vec![1], s.b..s.b + 1));
    out.push(("act_low".into(), vec![layout.act_dim], s.act_low));
    out.push(("act_high".into(), vec![layout.act_dim], s.act_high));
    out
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

impl PolicyFile {
    /// How many tensors the file holds: the snapshot's and the extra ones.
    pub fn tensor_count(&self) -> usize {
        snapshot_tensors(&self.layout).len() + self.extra.len()
    }

    /// The file's bytes. Fails on a snapshot of the wrong length, an invalid layout, an extra
    /// tensor whose name clashes with the snapshot's or whose values do not fill its shape,
    /// or a metadata key that is one of the layout's.
    pub fn to_bytes(&self, what: &str) -> Result<Vec<u8>, PolicyFileError> {
        let layout_err = |source| PolicyFileError::Layout { what: what.to_string(), source };
        self.layout.validate().map_err(layout_err)?;
        if self.values.len() != self.layout.len() {
            return Err(layout_err(SnapshotError::Length { expected: self.layout.len(), found: self.values.len() }));
        }
        let mut meta: HashMap<String, String> = HashMap::new();
        for (k, v) in &self.meta {
            if LAYOUT_KEYS.contains(&k.as_str()) {
                return Err(PolicyFileError::BadMeta {
                    what: what.to_string(),
                    key: LAYOUT_KEYS.iter().find(|l| **l == k).unwrap(),
                    value: v.clone(),
                    problem: "is written from the layout; the writer may not set it".into(),
                });
            }
            meta.insert(k.clone(), v.clone());
        }
        let l = &self.layout;
        let (decoder, decoder_hidden, decoder_input) = match &l.decoder {
            DecoderLayout::Identity => ("identity", String::new(), DecoderInput::Latent),
            DecoderLayout::Mlp { input, hidden } => ("mlp", hidden_list(hidden), *input),
        };
        for (k, v) in [
            ("format", FORMAT.to_string()),
            ("format_version", FORMAT_VERSION.to_string()),
            ("obs_dim", l.obs_dim.to_string()),
            ("act_dim", l.act_dim.to_string()),
            ("k", l.k.to_string()),
            ("latent_dim", l.latent_dim.to_string()),
            ("policy_hidden", hidden_list(&l.policy.hidden)),
            ("policy_head", l.policy.head.name().to_string()),
            ("decoder", decoder.to_string()),
            ("decoder_hidden", decoder_hidden),
            ("decoder_input", decoder_input.name().to_string()),
            ("layout_id", format!("{:#018x}", l.layout_id())),
        ] {
            meta.insert(k.to_string(), v);
        }
        let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = snapshot_tensors(l)
            .into_iter()
            .map(|(name, shape, range)| (name, shape, f32_bytes(&self.values[range])))
            .collect();
        for t in &self.extra {
            let bad = |problem: String| PolicyFileError::BadExtra { what: what.to_string(), name: t.name.clone(), problem };
            if tensors.iter().any(|(n, _, _)| *n == t.name) {
                return Err(bad("the name is one of the snapshot's tensors".into()));
            }
            let n: usize = t.shape.iter().product();
            if n != t.values.len() {
                return Err(bad(format!("shape {:?} holds {n} values, found {}", t.shape, t.values.len())));
            }
            tensors.push((t.name.clone(), t.shape.clone(), f32_bytes(&t.values)));
        }
        let views = tensors
            .iter()
            .map(|(name, shape, bytes)| {
                TensorView::new(Dtype::F32, shape.clone(), bytes).map(|v| (name.clone(), v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|source| PolicyFileError::Safetensors { what: what.to_string(), source })?;
        safetensors::serialize(views, Some(meta))
            .map_err(|source| PolicyFileError::Safetensors { what: what.to_string(), source })
    }

    /// Parses and checks a policy file's bytes; `what` names it in errors.
    pub fn from_bytes(bytes: &[u8], what: &str) -> Result<Self, PolicyFileError> {
        let w = || what.to_string();
        let st = SafeTensors::deserialize(bytes).map_err(|source| PolicyFileError::Safetensors { what: w(), source })?;
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|source| PolicyFileError::Safetensors { what: w(), source })?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |key: &'static str| meta.get(key).ok_or(PolicyFileError::MissingMeta { what: w(), key });
        let bad = |key: &'static str, value: &str, problem: &str| PolicyFileError::BadMeta {
            what: w(),
            key,
            value: value.to_string(),
            problem: problem.to_string(),
        };
        let format = get("format")?;
        if format != FORMAT {
            return Err(bad("format", format, &format!("expected {FORMAT:?}")));
        }
        let version = get("format_version")?;
        if version.parse::<u32>().ok() != Some(FORMAT_VERSION) {
            return Err(bad(
                "format_version",
                version,
                &format!("this build reads version {FORMAT_VERSION}; export the run again with this build"),
            ));
        }
        let dim = |key: &'static str| -> Result<usize, PolicyFileError> {
            let v = get(key)?;
            v.parse::<usize>().map_err(|_| bad(key, v, "expected a non-negative integer"))
        };
        // `256,256`, `400:selu,300:selu` (a bare width is ReLU, or `default` where given).
        let hidden_of = |key: &'static str, default: Activation| -> Result<Vec<Hidden>, PolicyFileError> {
            let v = get(key)?;
            let mut hidden = parse_hidden_list(v)
                .map_err(|e| bad(key, v, &format!("{e} (comma-separated, such as 256,256 or 400:selu,300:selu)")))?;
            for (h, text) in hidden.iter_mut().zip(v.split(',')) {
                if !text.contains(':') {
                    h.activation = default;
                }
            }
            Ok(hidden)
        };
        // Keys a file of the first format lacks: their values then are the only ones it had.
        let optional = |key: &'static str| meta.get(key).map(String::as_str);
        let head = match optional("policy_head") {
            None => PolicyHead::Deterministic,
            Some(v) => v.parse::<PolicyHead>().map_err(|e| bad("policy_head", v, &e))?,
        };
        let input = match optional("decoder_input") {
            None => DecoderInput::Latent,
            Some(v) => v.parse::<DecoderInput>().map_err(|e| bad("decoder_input", v, &e))?,
        };
        let decoder = match get("decoder")?.as_str() {
            "identity" => DecoderLayout::Identity,
            "mlp" => DecoderLayout::Mlp { input, hidden: hidden_of("decoder_hidden", Activation::Relu)? },
            // The first format's spelling of DynE's decoder: SeLU after every hidden layer.
            "selu_mlp" => DecoderLayout::Mlp { input, hidden: hidden_of("decoder_hidden", Activation::Selu)? },
            other => return Err(bad("decoder", other, "expected mlp or identity")),
        };
        let layout = SnapshotLayout {
            obs_dim: dim("obs_dim")?,
            act_dim: dim("act_dim")?,
            k: dim("k")?,
            latent_dim: dim("latent_dim")?,
            policy: PolicyLayout { head, hidden: hidden_of("policy_hidden", Activation::Relu)? },
            decoder,
        };
        layout.validate().map_err(|source| PolicyFileError::Layout { what: w(), source })?;
        let id = get("layout_id")?;
        let expected_id = format!("{:#018x}", layout.layout_id());
        if *id != expected_id {
            return Err(bad(
                "layout_id",
                id,
                &format!("the layout the metadata describe has id {expected_id}: written by another build's layout"),
            ));
        }
        let mut values = vec![0.0f32; layout.len()];
        let ours = snapshot_tensors(&layout);
        for (name, shape, range) in &ours {
            let t = st.tensor(name).map_err(|_| PolicyFileError::MissingTensor { what: w(), name: name.clone() })?;
            check_f32(&t, name, shape, what)?;
            read_f32(t.data(), &mut values[range.clone()]);
        }
        crate::snapshot::check_tail(&layout, &values).map_err(|source| PolicyFileError::Layout { what: w(), source })?;
        let mut extra = Vec::new();
        let mut names: Vec<&str> = st.names();
        names.sort_unstable();
        for name in names {
            if ours.iter().any(|(n, _, _)| n == name) {
                continue;
            }
            let t = st.tensor(name).map_err(|source| PolicyFileError::Safetensors { what: w(), source })?;
            if t.dtype() != Dtype::F32 {
                return Err(PolicyFileError::BadExtra {
                    what: w(),
                    name: name.to_string(),
                    problem: format!("dtype {:?}, expected F32", t.dtype()),
                });
            }
            let mut v = vec![0.0f32; t.data().len() / 4];
            read_f32(t.data(), &mut v);
            extra.push(NamedTensor { name: name.to_string(), shape: t.shape().to_vec(), values: v });
        }
        let meta = meta.into_iter().filter(|(k, _)| !LAYOUT_KEYS.contains(&k.as_str())).collect();
        Ok(Self { layout, values, meta, extra })
    }
}

fn check_f32(t: &TensorView<'_>, name: &str, shape: &[usize], what: &str) -> Result<(), PolicyFileError> {
    if t.dtype() != Dtype::F32 || t.shape() != shape {
        return Err(PolicyFileError::BadTensor {
            what: what.to_string(),
            name: name.to_string(),
            dtype: t.dtype(),
            shape: t.shape().to_vec(),
            expected: shape.to_vec(),
        });
    }
    Ok(())
}

fn read_f32(bytes: &[u8], out: &mut [f32]) {
    for (o, b) in out.iter_mut().zip(bytes.chunks_exact(4)) {
        *o = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(decoder: DecoderLayout, k: usize, latent_dim: usize) -> PolicyFile {
        let layout = SnapshotLayout { obs_dim: 5, act_dim: 2, k, latent_dim, policy: PolicyLayout::deterministic(&[7, 3]), decoder };
        let mut meta = BTreeMap::new();
        meta.insert("task".to_string(), "pusher".to_string());
        let extra = vec![NamedTensor { name: "encoder.head.weight".into(), shape: vec![2, 3], values: vec![1., 2., 3., 4., 5., 6.] }];
        PolicyFile { values: values(&layout), layout, meta, extra }
    }

    /// Values for `layout` with a tail the reader accepts.
    fn values(layout: &SnapshotLayout) -> Vec<f32> {
        let mut values: Vec<f32> = (0..layout.len()).map(|i| (i as f32 * 0.37).sin()).collect();
        // A tail the reader accepts: b > 0, low ≤ high.
        let s = layout.sections();
        values[s.b] = 1.5;
        values[s.act_low].copy_from_slice(&[-1.0, -2.0]);
        values[s.act_high].copy_from_slice(&[1.0, 0.5]);
        values
    }

    #[test]
    fn round_trips_every_decoder_bit_for_bit() {
        let state_mlp = DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden: vec![Hidden::new(4, Activation::Elu).normed()] };
        let mut gaussian = file(DecoderLayout::mlp(&[4], Activation::Relu), 3, 2);
        gaussian.layout.policy = PolicyLayout {
            head: PolicyHead::SquashedGaussian,
            hidden: vec![Hidden::new(7, Activation::Tanh).normed(), Hidden::new(3, Activation::Relu)],
        };
        gaussian.values = values(&gaussian.layout);
        for f in [
            file(DecoderLayout::mlp(&[4], Activation::Relu), 3, 2),
            file(DecoderLayout::mlp(&[4, 3], Activation::Selu), 3, 2),
            file(DecoderLayout::Identity, 1, 2),
            file(state_mlp, 3, 2),
            gaussian,
        ] {
            let bytes = f.to_bytes("test").unwrap();
            let back = PolicyFile::from_bytes(&bytes, "test").unwrap();
            assert_eq!(back, f);
        }
    }

    #[test]
    fn a_file_of_the_first_format_reads_as_what_it_was() {
        // Written before the layout described its heads: no policy_head or decoder_input, and
        // DynE's decoder as `selu_mlp` with bare widths.
        let f = file(DecoderLayout::mlp(&[4, 3], Activation::Selu), 3, 2);
        let bytes = f.to_bytes("test").unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let mut meta = header.metadata().clone().unwrap();
        assert_eq!(meta["decoder_hidden"], "4:selu,3:selu");
        meta.remove("policy_head");
        meta.remove("decoder_input");
        meta.insert("decoder".into(), "selu_mlp".into());
        meta.insert("decoder_hidden".into(), "4,3".into());
        let old = safetensors::serialize(st.tensors(), Some(meta)).unwrap();
        assert_eq!(PolicyFile::from_bytes(&old, "old").unwrap(), f);
    }

    #[test]
    fn a_normed_layer_has_its_gamma_and_beta_tensors() {
        let mut f = file(DecoderLayout::Identity, 1, 2);
        f.layout.policy.hidden[0] = f.layout.policy.hidden[0].normed();
        f.values = values(&f.layout);
        let bytes = f.to_bytes("test").unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let gamma = st.tensor("policy.0.norm.weight").unwrap();
        assert_eq!(gamma.shape(), [7]);
        // After layer 0's weight [5, 7] and bias [7].
        assert_eq!(&gamma.data()[..4], f.values[5 * 7 + 7].to_le_bytes());
        assert_eq!(st.tensor("policy.0.norm.bias").unwrap().shape(), [7]);
        assert!(st.tensor("policy.1.norm.weight").is_err(), "layer 1 has no norm");
    }

    #[test]
    fn the_tensors_lie_where_the_snapshot_puts_them() {
        let f = file(DecoderLayout::mlp(&[4], Activation::Relu), 3, 2);
        let bytes = f.to_bytes("test").unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(st.len(), f.tensor_count());
        let s = f.layout.sections();
        let b = st.tensor("b").unwrap();
        assert_eq!(b.data(), f.values[s.b].to_le_bytes());
        let w0 = st.tensor("decoder.0.weight").unwrap();
        assert_eq!(w0.shape(), [2, 4]);
        assert_eq!(&w0.data()[..4], f.values[s.decoder.start].to_le_bytes());
        let last = st.tensor("policy.2.bias").unwrap();
        assert_eq!(last.shape(), [2]);
        assert_eq!(&last.data()[4..], f.values[s.policy.end - 1].to_le_bytes());
    }

    #[test]
    fn damaged_files_are_refused_naming_the_problem() {
        let f = file(DecoderLayout::mlp(&[4], Activation::Relu), 3, 2);
        let good = f.to_bytes("p.safetensors").unwrap();
        let err = PolicyFile::from_bytes(&good[..good.len() - 8], "p.safetensors").unwrap_err().to_string();
        assert!(err.contains("p.safetensors: not a safetensors file"), "{err}");

        // A tensor left out.
        let st = SafeTensors::deserialize(&good).unwrap();
        let (_, header) = SafeTensors::read_metadata(&good).unwrap();
        let rewrite = |skip: &str, meta: HashMap<String, String>| {
            let kept: Vec<(String, TensorView<'_>)> = st.tensors().into_iter().filter(|(n, _)| n != skip).collect();
            safetensors::serialize(kept, Some(meta)).unwrap()
        };
        let meta = header.metadata().clone().unwrap();
        let err = PolicyFile::from_bytes(&rewrite("sigma", meta.clone()), "p").unwrap_err().to_string();
        assert_eq!(err, "p: tensor `sigma` is missing");

        // Metadata of another layout: the shapes no longer match.
        let mut other = meta.clone();
        other.insert("decoder_hidden".into(), "5".into());
        let id = SnapshotLayout { decoder: DecoderLayout::mlp(&[5], Activation::Relu), ..f.layout.clone() }.layout_id();
        other.insert("layout_id".into(), format!("{id:#018x}"));
        let err = PolicyFile::from_bytes(&rewrite("", other), "p").unwrap_err().to_string();
        assert!(err.contains("tensor `decoder.0.weight` has dtype F32 and shape [2, 4], expected F32 [2, 5]"), "{err}");

        // A stale layout id, a newer format version, a missing key.
        for (key, value, needle) in [
            ("layout_id", "0x0000000000000001", "written by another build's layout"),
            ("format_version", "2", "this build reads version 1"),
            ("k", "three", "expected a non-negative integer"),
        ] {
            let mut m = meta.clone();
            m.insert(key.into(), value.into());
            let err = PolicyFile::from_bytes(&rewrite("", m), "p").unwrap_err().to_string();
            assert!(err.contains(&format!("metadata `{key}` = {value:?}")) && err.contains(needle), "{err}");
        }
        let mut m = meta;
        m.remove("latent_dim");
        let err = PolicyFile::from_bytes(&rewrite("", m), "p").unwrap_err().to_string();
        assert!(err.contains("metadata `latent_dim` is missing"), "{err}");
    }

    #[test]
    fn writer_keys_may_not_shadow_the_layout() {
        let mut f = file(DecoderLayout::Identity, 1, 2);
        f.meta.insert("k".into(), "9".into());
        let err = f.to_bytes("p").unwrap_err().to_string();
        assert!(err.contains("metadata `k`"), "{err}");
        let mut f = file(DecoderLayout::Identity, 1, 2);
        f.extra[0].name = "mu".into();
        assert!(f.to_bytes("p").unwrap_err().to_string().contains("extra tensor `mu`"));
        let mut f = file(DecoderLayout::Identity, 1, 2);
        f.values.pop();
        let err = f.to_bytes("p").unwrap_err().to_string();
        assert!(err.contains("floats for this layout") && err.contains(&format!("found {}", f.values.len())), "{err}");
    }
}
