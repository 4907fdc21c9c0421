//! What the small single-step representations built on burn's layers share (PGRA's and
//! MERLION's, `repr::pgra`, `repr::merlion`): ReLU stacks of linear layers, rows in and out of
//! tensors, the squashing into the action bounds, and their training state as bytes.
//!
//! The state is a [`crate::frame`] of the method's own kind, laid out as the VAEs'
//! (`cond_vae/state.rs`): a structured head (the config as JSON, the env, the range, the
//! parameter list), then per parameter in visit order its values and, once it has had a step,
//! its Adam moments, so that the next update after a load is bit-identical to the original's.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::adam::FusedAdam;
use super::range::LatentRange;
use super::state::{bad, collect_params, read_param, restore_params, write_param};
use super::{EnvDims, ReprError};
use crate::frame::{self, FrameReader, Kind};

/// Linear layers through `dims` (`[input, hidden…, output]`).
pub(crate) fn stack(dims: &[usize], device: &Device) -> Vec<Linear> {
    dims.windows(2).map(|w| LinearConfig::new(w[0], w[1]).init(device)).collect()
}

/// `x` through `layers`, ReLU after every layer but the last.
pub(crate) fn forward(layers: &[Linear], x: Tensor<2>) -> Tensor<2> {
    let (last, hidden) = layers.split_last().expect("at least one layer");
    let mut h = x;
    for layer in hidden {
        h = relu(layer.forward(h));
    }
    last.forward(h)
}

/// `[n, d]` rows as a tensor on `device`.
pub(crate) fn rows(device: &Device, v: &[f32], n: usize, d: usize) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), [n, d]), device)
}

/// A tensor's values on the host.
pub(crate) fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 values")
}

/// `mid + half · tanh(raw)`: the action inside `env`'s bounds, as the snapshot's decoder
/// squashes it (`protocol::snapshot::squash_to_bounds`).
pub(crate) fn squash(raw: Tensor<2>, env: &EnvDims, device: &Device) -> Tensor<2> {
    let (low, high) = (&env.act_low, &env.act_high);
    let mid: Vec<f32> = low.iter().zip(high).map(|(l, h)| 0.5 * (h + l)).collect();
    let half: Vec<f32> = low.iter().zip(high).map(|(l, h)| 0.5 * (h - l)).collect();
    let d = mid.len();
    raw.tanh() * rows(device, &half, 1, d) + rows(device, &mid, 1, d)
}

#[derive(Serialize, Deserialize)]
struct Head {
    /// The config as JSON text (a build that adds a field with its default still reads it).
    config: String,
    obs_dim: usize,
    act_dim: usize,
    act_low: Vec<f32>,
    act_high: Vec<f32>,
    mu: Vec<f32>,
    sigma: Vec<f32>,
    b: f32,
    /// Per parameter in visit order: its length and its Adam step count, if it has had one.
    params: Vec<(u64, Option<i32>)>,
}

/// The state of a representation made of `nets`, stepped by `optim`, acting in `range`.
pub(crate) fn write_state<C: Serialize, M: Module>(kind: &Kind, cfg: &C, env: &EnvDims, range: &LatentRange, nets: &M, optim: &FusedAdam) -> Vec<u8> {
    let params = collect_params(nets);
    let head = Head {
        config: serde_json::to_string(cfg).expect("a config always serialises"),
        obs_dim: env.obs_dim,
        act_dim: env.act_dim,
        act_low: env.act_low.clone(),
        act_high: env.act_high.clone(),
        mu: range.mu.clone(),
        sigma: range.sigma.clone(),
        b: range.b,
        params: params.iter().map(|(id, v)| (v.len() as u64, optim.moments(*id).map(|(_, _, t)| t))).collect(),
    };
    frame::to_vec(kind, |w| {
        w.structured(&head)?;
        for (id, values) in &params {
            write_param(w, optim, *id, values)?;
        }
        Ok(())
    })
}

/// Reads a state written by [`write_state`] into `nets` and `optim` and returns its range. The
/// config must equal `cfg`, the env `env`, the range be of `latent_dim`: everything is read and
/// checked before anything changes. `label` names the representation in errors.
#[allow(clippy::too_many_arguments)]
pub(crate) fn read_state<C: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug, M: Module>(
    bytes: &[u8],
    kind: &Kind,
    label: &str,
    cfg: &C,
    env: &EnvDims,
    latent_dim: usize,
    nets: &mut Option<M>,
    optim: &mut FusedAdam,
) -> Result<LatentRange, ReprError> {
    let mut r = FrameReader::open_slice(bytes, kind, format!("{label} representation state"))?;
    let head: Head = r.structured("head: config, env, range, parameter list")?;
    let saved_cfg: C = serde_json::from_str(&head.config).map_err(|e| bad("config", format!("a {label} config as JSON"), e.to_string()))?;
    if &saved_cfg != cfg {
        return Err(bad("config", format!("{cfg:?}"), format!("{saved_cfg:?}")));
    }
    let found = (head.obs_dim, head.act_dim, head.act_low, head.act_high);
    let expected = (env.obs_dim, env.act_dim, env.act_low.clone(), env.act_high.clone());
    if found != expected {
        return Err(bad("env (obs_dim, act_dim, low, high)", format!("{expected:?}"), format!("{found:?}")));
    }
    if head.mu.len() != latent_dim || head.sigma.len() != latent_dim || !(head.b.is_finite() && head.b > 0.0) {
        return Err(bad("range", format!("{latent_dim} centres and half-widths, b > 0"), format!("{} and {}, b {}", head.mu.len(), head.sigma.len(), head.b)));
    }
    let current = collect_params(nets.as_ref().expect("networks present between steps"));
    if current.len() != head.params.len() {
        return Err(bad("parameter count", current.len().to_string(), head.params.len().to_string()));
    }
    let mut saved = Vec::with_capacity(current.len());
    for ((_, now), &(len, step)) in current.iter().zip(&head.params) {
        saved.push(read_param(&mut r, now.len(), len, step)?);
    }
    r.finish()?;
    let ids = current.into_iter().map(|(id, _)| id).collect();
    let mut load = restore_params(optim, ids, saved);
    *nets = nets.take().map(|m| m.map(&mut load));
    Ok(LatentRange { mu: head.mu, sigma: head.sigma, b: head.b })
}
