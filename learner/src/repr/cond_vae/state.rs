//! A state-conditioned VAE's training state as bytes, for checkpoints
//! ([`crate::repr::Representation::state_to_bytes`], [`crate::repr::Representation::load_state`]):
//! its head and the two directions, in the method's own frame kind ([`VaeSpec::STATE_KIND`]).
//! Laid out as ACR's (`acr/state.rs`): a
//! structured head, then per parameter in visit order its values and, once it has had a step,
//! its Adam moments, so that the next update after a load is bit-identical to the original's.

use burn::module::Module;
use serde::{Deserialize, Serialize};

use super::{CondVae, VaeSpec};
use crate::frame::{self, FrameReader};
use crate::repr::range::LatentRange;
use crate::repr::state::{bad, collect_params, read_param, restore_params, write_param};
use crate::repr::ReprError;

#[derive(Serialize, Deserialize)]
struct StateHead {
    /// The config as JSON text (a build that adds a field with its default still reads it).
    config: String,
    obs_dim: usize,
    act_dim: usize,
    act_low: Vec<f32>,
    act_high: Vec<f32>,
    residual_norm: (Vec<f32>, Vec<f32>),
    mu: Vec<f32>,
    sigma: Vec<f32>,
    b: f32,
    /// Per parameter in visit order: its length and its Adam step count, if it has had one.
    params: Vec<(u64, Option<i32>)>,
}

impl<C: VaeSpec> CondVae<C> {
    /// [`crate::repr::Representation::state_to_bytes`].
    pub(super) fn write_state(&self) -> Vec<u8> {
        let params = collect_params(self.nets());
        let head = StateHead {
            config: serde_json::to_string(&self.cfg).expect("a config always serialises"),
            obs_dim: self.env.obs_dim,
            act_dim: self.env.act_dim,
            act_low: self.env.act_low.clone(),
            act_high: self.env.act_high.clone(),
            residual_norm: self.residual_norm.clone(),
            mu: self.range.mu.clone(),
            sigma: self.range.sigma.clone(),
            b: self.range.b,
            params: params.iter().map(|(id, v)| (v.len() as u64, self.optim.moments(*id).map(|(_, _, t)| t))).collect(),
        };
        frame::to_vec(&C::STATE_KIND, |w| {
            w.structured(&head)?;
            for (id, values) in &params {
                write_param(w, &self.optim, *id, values)?;
            }
            Ok(())
        })
    }

    /// [`crate::repr::Representation::load_state`]: everything is read and checked before
    /// anything changes.
    pub(super) fn read_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        let what = format!("{} representation state", C::LABEL);
        let mut r = FrameReader::open_slice(bytes, &C::STATE_KIND, &what)?;
        let head: StateHead = r.structured("head: config, env, whitening, range, parameter list")?;
        let cfg: C = serde_json::from_str(&head.config)
            .map_err(|e| bad("config", format!("a {} config as JSON", C::LABEL), e.to_string()))?;
        if cfg != self.cfg {
            return Err(bad("config", format!("{:?}", self.cfg), format!("{cfg:?}")));
        }
        let env = (head.obs_dim, head.act_dim, head.act_low, head.act_high);
        let expected = (self.env.obs_dim, self.env.act_dim, self.env.act_low.clone(), self.env.act_high.clone());
        if env != expected {
            return Err(bad("env (obs_dim, act_dim, low, high)", format!("{expected:?}"), format!("{env:?}")));
        }
        let (obs, lat) = (self.env.obs_dim, self.latent_dim);
        if head.residual_norm.0.len() != obs || head.residual_norm.1.len() != obs {
            return Err(bad("residual whitening", format!("{obs} means and deviations"), "other sizes"));
        }
        if head.mu.len() != lat || head.sigma.len() != lat || !(head.b.is_finite() && head.b > 0.0) {
            return Err(bad("range", format!("{lat} centres and half-widths, b > 0"), format!("{} and {}, b {}", head.mu.len(), head.sigma.len(), head.b)));
        }
        let current = collect_params(self.nets());
        if current.len() != head.params.len() {
            return Err(bad("parameter count", current.len().to_string(), head.params.len().to_string()));
        }
        let mut saved = Vec::with_capacity(current.len());
        for ((_, now), &(len, step)) in current.iter().zip(&head.params) {
            saved.push(read_param(&mut r, now.len(), len, step)?);
        }
        r.finish()?;
        let ids = current.into_iter().map(|(id, _)| id).collect();
        let mut load = restore_params(&mut self.optim, ids, saved);
        self.nets = self.nets.take().map(|m| m.map(&mut load));
        self.residual_norm = head.residual_norm;
        self.range = LatentRange { mu: head.mu, sigma: head.sigma, b: head.b };
        Ok(())
    }
}
