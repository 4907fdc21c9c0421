//! ACR's training state as bytes, for checkpoints
//! ([`crate::repr::Representation::state_to_bytes`], [`crate::repr::Representation::load_state`]): its frame kind, its head and the two directions.

use burn::module::{Module, ParamId};
use serde::{Deserialize, Serialize};

use super::Acr;
use crate::frame::{self, FrameReader, Kind};
use crate::repr::adam::FusedAdam;
use crate::repr::state::{SavedParam, collect_params, read_param, restore_params, write_param};
use crate::repr::config::AcrConfig;
use crate::repr::range::LatentRange;
use crate::repr::ReprError;

/// The ACR state's frame ([`crate::frame`]). 3: the frame (2 had its own layout and an FNV-1a
/// checksum; 2 added the state statistics).
pub const ACR_STATE_KIND: Kind = Kind {
    magic: *b"ACRREPR\0",
    version: 3,
    name: "an ACR representation state",
    old_version_hint: " (it was written by an older build: start a new run)",
};

/// The ACR state's first section: everything but the float arrays of the networks and of the
/// range's reference chunks, which follow as `f32` sections (see [`Acr::write_state`]).
#[derive(Serialize, Deserialize)]
struct StateHead {
    /// The config as JSON text, not bincode: bincode is positional, JSON lets a build that
    /// added a config field (with its default) still read the state (see [`crate::frame`]).
    config: String,
    obs_dim: usize,
    act_dim: usize,
    act_low: Vec<f32>,
    act_high: Vec<f32>,
    mu: Vec<f32>,
    sigma: Vec<f32>,
    b: f32,
    /// The state statistics `(mean, std)` of `state_scale = "standardised"`; none before
    /// they are computed.
    state_norm: Option<(Vec<f32>, Vec<f32>)>,
    /// Per network (encoder, models, decoder), per parameter in the module's visit order.
    nets: [Vec<ParamHead>; 3],
}

/// One parameter of a saved state.
#[derive(Serialize, Deserialize)]
struct ParamHead {
    /// Its number of values.
    len: u64,
    /// Its Adam step count, if it has had a step (then its moments `m`, `v` are saved).
    adam_step: Option<i32>,
}

/// Checkpoints ([`crate::repr::Representation::state_to_bytes`],
/// [`crate::repr::Representation::load_state`]).
impl Acr {
    /// A frame of kind [`ACR_STATE_KIND`]: the `StateHead` (config as JSON, env, range, state
    /// statistics, each parameter's length and Adam step), the range's reference chunks
    /// (`f32`, empty before the first range), then per network (encoder, models, decoder) and
    /// per parameter in visit order its values and, if it has had a step, its Adam `m` and `v`
    /// (`f32` sections each).
    pub(super) fn write_state(&self) -> Vec<u8> {
        let nets: [(Vec<(ParamId, Vec<f32>)>, &FusedAdam); 3] = [
            (collect_params(self.encoder()), &self.encoder_optim),
            (collect_params(self.models()), &self.model_optim),
            (collect_params(self.decoder()), &self.decoder_optim),
        ];
        let head = StateHead {
            config: serde_json::to_string(&self.cfg).expect("a config always serialises"),
            obs_dim: self.env.obs_dim,
            act_dim: self.env.act_dim,
            act_low: self.env.act_low.clone(),
            act_high: self.env.act_high.clone(),
            mu: self.range.mu.clone(),
            sigma: self.range.sigma.clone(),
            b: self.range.b,
            state_norm: self.state_norm.clone(),
            nets: nets.each_ref().map(|(params, optim)| {
                params
                    .iter()
                    .map(|(id, values)| ParamHead { len: values.len() as u64, adam_step: optim.moments(*id).map(|(_, _, t)| t) })
                    .collect()
            }),
        };
        frame::to_vec(&ACR_STATE_KIND, |w| {
            w.structured(&head)?;
            w.f32s(&[self.range_reference.as_deref().unwrap_or(&[])])?;
            for (params, optim) in &nets {
                for (id, values) in params {
                    write_param(w, optim, *id, values)?;
                }
            }
            Ok(())
        })
    }

    /// Reads and checks the whole state into temporaries, then replaces the representation's.
    pub(super) fn read_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        use crate::repr::state::bad;
        let mut r = FrameReader::open_slice(bytes, &ACR_STATE_KIND, "ACR representation state")?;
        let head: StateHead = r.structured("head: config, env, range, parameter list")?;
        let cfg: AcrConfig =
            serde_json::from_str(&head.config).map_err(|e| bad("config", "an ACR config as JSON", e.to_string()))?;
        if cfg != self.cfg {
            return Err(bad("config", format!("{:?}", self.cfg), format!("{cfg:?}")));
        }
        let env = (head.obs_dim, head.act_dim, head.act_low, head.act_high);
        let expected = (self.env.obs_dim, self.env.act_dim, self.env.act_low.clone(), self.env.act_high.clone());
        if env != expected {
            return Err(bad("env (obs_dim, act_dim, low, high)", format!("{expected:?}"), format!("{env:?}")));
        }
        let (mu, sigma, b) = (head.mu, head.sigma, head.b);
        if mu.len() != self.latent_dim || sigma.len() != self.latent_dim {
            return Err(bad("range", format!("{} values of mu and sigma", self.latent_dim), format!("{} and {}", mu.len(), sigma.len())));
        }
        let obs_dim = self.env.obs_dim;
        if let Some((mean, std)) = &head.state_norm
            && (mean.len() != obs_dim || std.len() != obs_dim)
        {
            return Err(bad(
                "state statistics",
                format!("none or {obs_dim} means and standard deviations"),
                format!("{} and {}", mean.len(), std.len()),
            ));
        }
        let reference = r.f32s("range reference chunks")?;
        let chunk_len = self.cfg.k * self.env.act_dim;
        if !reference.is_empty() && reference.len() != self.cfg.range_batch_size * chunk_len {
            return Err(bad(
                "range reference chunks",
                format!("none or {} chunks of {chunk_len} values", self.cfg.range_batch_size),
                format!("{} values", reference.len()),
            ));
        }
        // Read and check all three networks before changing anything.
        let current = [
            collect_params(self.encoder()),
            collect_params(self.models()),
            collect_params(self.decoder()),
        ];
        let mut saved: Vec<Vec<SavedParam>> = Vec::new();
        for (params, heads) in current.iter().zip(&head.nets) {
            if heads.len() != params.len() {
                return Err(bad("parameter count", params.len().to_string(), heads.len().to_string()));
            }
            let mut net = Vec::with_capacity(params.len());
            for ((_, values), p) in params.iter().zip(heads) {
                net.push(read_param(&mut r, values.len(), p.len, p.adam_step)?);
            }
            saved.push(net);
        }
        r.finish()?;

        let mut saved = saved.into_iter();
        let [enc_ids, model_ids, dec_ids] = current.map(|p| p.into_iter().map(|(id, _)| id).collect::<Vec<_>>());
        let mut load = restore_params(&mut self.encoder_optim, enc_ids, saved.next().expect("three nets"));
        self.encoder = self.encoder.take().map(|m| m.map(&mut load));
        let mut load = restore_params(&mut self.model_optim, model_ids, saved.next().expect("three nets"));
        self.models = self.models.take().map(|m| m.map(&mut load));
        let mut load = restore_params(&mut self.decoder_optim, dec_ids, saved.next().expect("three nets"));
        self.decoder = self.decoder.take().map(|m| m.map(&mut load));
        self.range = LatentRange { mu, sigma, b };
        self.range_reference = (!reference.is_empty()).then_some(reference);
        self.state_norm = head.state_norm;
        Ok(())
    }
}
