//! DynE's training state as bytes, for checkpoints
//! ([`crate::repr::Representation::state_to_bytes`], [`crate::repr::Representation::load_state`]):
//! its frame kind, its head and the two directions.

use burn::module::Module;
use serde::{Deserialize, Serialize};

use super::{Dyne, DyneConfig};
use crate::frame::{self, FrameReader, Kind};
use crate::repr::range::LatentRange;
use crate::repr::state::{LoadParams, bad, collect_params};
use crate::repr::ReprError;

impl Dyne {
    /// [`Representation::state_to_bytes`]: the head, then every network's parameters.
    pub(super) fn write_state(&self) -> Vec<u8> {
        let nets = [
            collect_params(self.encoder.as_ref().expect("encoder")),
            collect_params(self.model.as_ref().expect("model")),
            collect_params(self.decoder.as_ref().expect("decoder")),
        ];
        let head = StateHead {
            config: serde_json::to_string(&self.cfg).expect("a config always serialises"),
            k: self.k,
            obs_dim: self.env.obs_dim,
            act_dim: self.env.act_dim,
            act_low: self.env.act_low.clone(),
            act_high: self.env.act_high.clone(),
            effect_norm: self.effect_norm.clone(),
            state_norm: self.state_norm.clone(),
            latent_norm: self.latent_norm.clone(),
            b: self.range.b,
            lens: nets.each_ref().map(|n| n.iter().map(|(_, v)| v.len() as u64).collect()),
        };
        frame::to_vec(&DYNE_STATE_KIND, |w| {
            w.structured(&head)?;
            for net in &nets {
                for (_, values) in net {
                    w.f32s(&[values])?;
                }
            }
            Ok(())
        })
    }

    /// [`Representation::load_state`]: all or nothing.
    pub(super) fn read_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        let mut r = FrameReader::open_slice(bytes, &DYNE_STATE_KIND, "DynE representation state")?;
        let head: StateHead = r.structured("head: config, env, whitening, parameter list")?;
        let cfg: DyneConfig = serde_json::from_str(&head.config).map_err(|e| bad("config", "a DynE config as JSON", e.to_string()))?;
        if cfg != self.cfg || head.k != self.k {
            return Err(bad("config", format!("{:?}, k {}", self.cfg, self.k), format!("{cfg:?}, k {}", head.k)));
        }
        let env = (head.obs_dim, head.act_dim, head.act_low, head.act_high);
        let expected = (self.env.obs_dim, self.env.act_dim, self.env.act_low.clone(), self.env.act_high.clone());
        if env != expected {
            return Err(bad("env (obs_dim, act_dim, low, high)", format!("{expected:?}"), format!("{env:?}")));
        }
        let sized = |(m, s): &(Vec<f32>, Vec<f32>), d: usize| m.len() == d && s.len() == d;
        if !sized(&head.effect_norm, self.env.obs_dim) || !sized(&head.state_norm, self.env.obs_dim) || !sized(&head.latent_norm, self.latent_dim) {
            return Err(bad("whitening", format!("{} and {} values", self.env.obs_dim, self.latent_dim), "other sizes"));
        }
        if !(head.b.is_finite() && head.b > 0.0) {
            return Err(bad("max_embedding", "a finite value above 0", head.b.to_string()));
        }
        let current = [
            collect_params(self.encoder.as_ref().expect("encoder")),
            collect_params(self.model.as_ref().expect("model")),
            collect_params(self.decoder.as_ref().expect("decoder")),
        ];
        let mut saved: Vec<Vec<Vec<f32>>> = Vec::new();
        for (params, lens) in current.iter().zip(&head.lens) {
            if params.len() != lens.len() {
                return Err(bad("parameter count", params.len().to_string(), lens.len().to_string()));
            }
            let mut net = Vec::with_capacity(params.len());
            for ((_, values), &len) in params.iter().zip(lens) {
                if len != values.len() as u64 {
                    return Err(bad("parameter length", values.len().to_string(), len.to_string()));
                }
                let mut v = vec![0.0; values.len()];
                r.f32s_into("parameter", &mut v)?;
                net.push(v);
            }
            saved.push(net);
        }
        r.finish()?;
        let mut saved = saved.into_iter();
        let load = |values: Vec<Vec<f32>>| LoadParams { values: values.into_iter() };
        let mut l = load(saved.next().expect("three nets"));
        self.encoder = self.encoder.take().map(|m| m.map(&mut l));
        let mut l = load(saved.next().expect("three nets"));
        self.model = self.model.take().map(|m| m.map(&mut l));
        let mut l = load(saved.next().expect("three nets"));
        self.decoder = self.decoder.take().map(|m| m.map(&mut l));
        self.effect_norm = head.effect_norm;
        self.state_norm = head.state_norm;
        self.latent_norm = head.latent_norm;
        self.range = LatentRange::fixed(self.latent_dim, head.b);
        Ok(())
    }
}

#[derive(Serialize, Deserialize)]
struct StateHead {
    config: String,
    k: usize,
    obs_dim: usize,
    act_dim: usize,
    act_low: Vec<f32>,
    act_high: Vec<f32>,
    effect_norm: (Vec<f32>, Vec<f32>),
    state_norm: (Vec<f32>, Vec<f32>),
    latent_norm: (Vec<f32>, Vec<f32>),
    b: f32,
    /// Parameter lengths of the encoder, the forward model and the decoder, in visit order.
    lens: [Vec<u64>; 3],
}

/// The DynE state's frame ([`crate::frame`]).
pub const DYNE_STATE_KIND: Kind = Kind {
    magic: *b"DYNEREPR",
    version: 1,
    name: "a DynE representation state",
    old_version_hint: " (it was written by an older build: start a new run)",
};

