//! The parameters of `E_φ`, `P̂` and `R̂` on the host for the fast step: moved out of the burn
//! modules and back without a copy where burn allows ([`HostParams::take`],
//! [`HostParams::put_back`]), with the index of every layer's weight and bias ([`Layout`]);
//! `P̂` and `R̂` as the kit's [`Mlp`]s over them ([`Model`]).

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::nn::{LayerNorm, Linear};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};

use super::super::encoder::CausalTransformer;
use super::super::models::BisimModels;
use crate::nn::{Activation, Dense, Layer, Mlp, MlpGrads, MlpParams};

/// One parameter copied to the host.
#[derive(Debug, Clone)]
pub struct HostParam {
    /// A path like `encoder.blocks.0.qkv.weight`.
    pub name: String,
    pub id: ParamId,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
    /// Part of `E_φ` (the encoder's optimiser) rather than of `P̂`, `R̂`.
    pub encoder: bool,
    /// How the tensor is rebuilt by [`HostParams::put_back`].
    pub(super) require_grad: bool,
    pub(super) autodiff: bool,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Lin {
    pub(super) w: usize,
    pub(super) b: usize,
    pub(super) din: usize,
    pub(super) dout: usize,
}

impl Lin {
    pub(super) fn dense(self) -> Dense {
        Dense {
            din: self.din,
            dout: self.dout,
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Ln {
    pub(super) g: usize,
    pub(super) b: usize,
}

/// One layer of `P̂` or `R̂`: its dense layer and, where it has one, its layer norm.
#[derive(Debug, Clone, Copy)]
pub(super) struct ModelLayer {
    pub(super) lin: Lin,
    pub(super) norm: Option<Ln>,
}

/// `P̂` or `R̂`: the kit's [`Mlp`] and where each of its layers' parameters sit.
#[derive(Debug, Clone)]
pub(super) struct Model {
    pub(super) mlp: Mlp,
    pub(super) layers: Vec<ModelLayer>,
}

impl Model {
    /// `layers` with their activations, the last one's the identity.
    fn new(layers: Vec<(ModelLayer, Activation)>) -> Self {
        let mlp = Mlp::new(
            layers
                .iter()
                .map(|&(l, act)| {
                    let layer = Layer::new(l.lin.din, l.lin.dout, act);
                    if l.norm.is_some() { layer.with_norm() } else { layer }
                })
                .collect(),
        );
        Self {
            mlp,
            layers: layers.into_iter().map(|(l, _)| l).collect(),
        }
    }

    /// The model's parameters in `p`, as the kit's MLP reads them.
    pub(super) fn params<'a>(&'a self, p: &'a HostParams) -> ModelParams<'a> {
        ModelParams {
            p,
            layers: &self.layers,
        }
    }

    /// The model's gradients in `grads` (one per parameter of the [`HostParams`]).
    pub(super) fn grads<'a>(&'a self, grads: &'a mut [Vec<f32>]) -> ModelGrads<'a> {
        ModelGrads {
            grads,
            layers: &self.layers,
        }
    }
}

pub(super) struct ModelParams<'a> {
    p: &'a HostParams,
    layers: &'a [ModelLayer],
}

impl MlpParams for ModelParams<'_> {
    #[inline(always)]
    fn dense(&self, layer: usize) -> (&[f32], &[f32]) {
        let l = self.layers[layer].lin;
        (self.p.data(l.w), self.p.data(l.b))
    }

    #[inline(always)]
    fn norm(&self, layer: usize) -> (&[f32], &[f32]) {
        let l = self.layers[layer].norm.expect("a layer with a norm");
        (self.p.data(l.g), self.p.data(l.b))
    }
}

pub(super) struct ModelGrads<'a> {
    grads: &'a mut [Vec<f32>],
    layers: &'a [ModelLayer],
}

impl MlpGrads for ModelGrads<'_> {
    #[inline(always)]
    fn dense(&mut self, layer: usize) -> (&mut [f32], &mut [f32]) {
        let l = self.layers[layer].lin;
        pair_mut(self.grads, l.w, l.b)
    }

    #[inline(always)]
    fn norm(&mut self, layer: usize) -> (&mut [f32], &mut [f32]) {
        let l = self.layers[layer].norm.expect("a layer with a norm");
        pair_mut(self.grads, l.g, l.b)
    }
}

/// Two distinct gradient buffers, both writable.
#[inline(always)]
pub(super) fn pair_mut(grads: &mut [Vec<f32>], i: usize, j: usize) -> (&mut [f32], &mut [f32]) {
    assert_ne!(i, j, "one buffer twice");
    if i < j {
        let (lo, hi) = grads.split_at_mut(j);
        (&mut lo[i], &mut hi[0])
    } else {
        let (lo, hi) = grads.split_at_mut(i);
        (&mut hi[0], &mut lo[j])
    }
}

#[derive(Debug, Clone, Copy)]
pub(super) struct BlockIdx {
    pub(super) ln_1: Ln,
    pub(super) qkv: Lin,
    pub(super) proj: Lin,
    pub(super) ln_2: Ln,
    pub(super) ff_in: Lin,
    pub(super) ff_out: Lin,
}

#[derive(Debug, Clone)]
pub(super) struct Layout {
    pub(super) embed: Lin,
    pub(super) step: usize,
    pub(super) blocks: Vec<BlockIdx>,
    pub(super) ln_f: Ln,
    pub(super) head: Lin,
    /// `P̂`: `fc_in → norm → ReLU → fc_out`.
    pub(super) transition: Model,
    /// `R̂`: `fc_1 → ReLU → fc_2 → ReLU → fc_3`.
    pub(super) reward: Model,
}

/// The encoder's and the models' parameters on the host, with where each one sits.
#[derive(Debug, Clone)]
pub struct HostParams {
    pub params: Vec<HostParam>,
    pub(super) layout: Layout,
    pub(super) heads: usize,
    pub(super) dropout: f64,
    /// The modules' device without autodiff (where `put_back` builds the tensors).
    pub(super) device: Device,
    /// Where each parameter id sits in `params`.
    pub(super) index: HashMap<ParamId, usize>,
}

pub(super) fn host_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.inner()
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 parameter")
}

pub(super) struct Builder {
    pub(super) params: Vec<HostParam>,
    /// Copy the values (`extract`), or leave them empty for `take` to move in.
    pub(super) copy: bool,
    pub(super) device: Option<Device>,
}

impl Builder {
    pub(super) fn param<const D: usize>(
        &mut self,
        name: String,
        p: &Param<Tensor<D>>,
        encoder: bool,
    ) -> usize {
        let t = p.val();
        self.device
            .get_or_insert_with(|| t.clone().inner().device());
        self.params.push(HostParam {
            name,
            id: p.id,
            shape: t.dims().to_vec(),
            require_grad: t.is_require_grad(),
            autodiff: t.is_autodiff(),
            data: if self.copy { host_vec(t) } else { Vec::new() },
            encoder,
        });
        self.params.len() - 1
    }

    pub(super) fn lin(&mut self, name: &str, l: &Linear, encoder: bool) -> Lin {
        let [din, dout] = l.weight.val().dims();
        let w = self.param(format!("{name}.weight"), &l.weight, encoder);
        let bias = l.bias.as_ref().expect("linear layers have a bias");
        let b = self.param(format!("{name}.bias"), bias, encoder);
        Lin { w, b, din, dout }
    }

    pub(super) fn ln(&mut self, name: &str, l: &LayerNorm, encoder: bool) -> Ln {
        let g = self.param(format!("{name}.gamma"), &l.gamma, encoder);
        let beta = l.beta.as_ref().expect("layer norms have a bias");
        let b = self.param(format!("{name}.beta"), beta, encoder);
        Ln { g, b }
    }
}

impl HostParams {
    /// Copies the parameters of a Transformer encoder and the models to the host.
    pub fn extract(enc: &CausalTransformer, models: &BisimModels) -> Self {
        Self::build(enc, models, true)
    }

    /// Moves the parameters out of the modules (burn's buffers without a copy where nothing
    /// else holds them), leaving empty placeholders in their place: the modules are unusable
    /// until [`Self::put_back`] returns the values to them.
    pub fn take(
        enc: CausalTransformer,
        models: BisimModels,
    ) -> (Self, CausalTransformer, BisimModels) {
        let mut host = Self::build(&enc, &models, false);
        let enc = host.move_values(enc, Direction::Out);
        let models = host.move_values(models, Direction::Out);
        (host, enc, models)
    }

    /// Gives every parameter's values back to `module` (the modules [`Self::take`] emptied, or
    /// any with the same parameter ids, whose values it replaces), keeping ids, shapes and
    /// autodiff settings. The values move: this copy's `data` is empty afterwards.
    pub fn put_back<M: Module>(&mut self, module: M) -> M {
        self.move_values(module, Direction::In)
    }

    pub(super) fn move_values<M: Module>(&mut self, module: M, direction: Direction) -> M {
        module.map(&mut Mover {
            host: self,
            direction,
        })
    }

    pub(super) fn build(enc: &CausalTransformer, models: &BisimModels, copy: bool) -> Self {
        let mut b = Builder {
            params: Vec::new(),
            copy,
            device: None,
        };
        let embed = b.lin("encoder.embed_action", &enc.embed_action, true);
        let step = b.param("encoder.embed_step".into(), &enc.embed_step, true);
        let blocks = enc
            .blocks
            .iter()
            .enumerate()
            .map(|(i, blk)| {
                let p = format!("encoder.blocks.{i}");
                BlockIdx {
                    ln_1: b.ln(&format!("{p}.ln_1"), &blk.ln_1, true),
                    qkv: b.lin(&format!("{p}.qkv"), &blk.qkv, true),
                    proj: b.lin(&format!("{p}.proj"), &blk.proj, true),
                    ln_2: b.ln(&format!("{p}.ln_2"), &blk.ln_2, true),
                    ff_in: b.lin(&format!("{p}.ff_in"), &blk.ff_in, true),
                    ff_out: b.lin(&format!("{p}.ff_out"), &blk.ff_out, true),
                }
            })
            .collect();
        let ln_f = b.ln("encoder.ln_f", &enc.ln_f, true);
        let head = b.lin("encoder.head", &enc.head, true);
        let (t, r) = (&models.transition, &models.reward);
        let layout = Layout {
            embed,
            step,
            blocks,
            ln_f,
            head,
            transition: Model::new(vec![
                (
                    ModelLayer {
                        lin: b.lin("models.transition.fc_in", &t.fc_in, false),
                        norm: Some(b.ln("models.transition.norm", &t.norm, false)),
                    },
                    Activation::Relu,
                ),
                (plain(b.lin("models.transition.fc_out", &t.fc_out, false)), Activation::Identity),
            ]),
            reward: Model::new(vec![
                (plain(b.lin("models.reward.fc_1", &r.fc_1, false)), Activation::Relu),
                (plain(b.lin("models.reward.fc_2", &r.fc_2, false)), Activation::Relu),
                (plain(b.lin("models.reward.fc_3", &r.fc_3, false)), Activation::Identity),
            ]),
        };
        let index = b
            .params
            .iter()
            .enumerate()
            .map(|(i, p)| (p.id, i))
            .collect();
        Self {
            params: b.params,
            layout,
            heads: enc.n_heads,
            dropout: enc.dropout,
            device: b.device.expect("the encoder has parameters"),
            index,
        }
    }

    /// Zeroed gradients, one per parameter.
    pub fn zero_grads(&self) -> Vec<Vec<f32>> {
        self.params
            .iter()
            .map(|p| vec![0.0; p.data.len()])
            .collect()
    }

    /// Gradients from burn's `backward()` (for the reference path), in this list's order.
    pub fn grads_from_burn(
        &self,
        enc: &mut GradientsParams,
        models: &mut GradientsParams,
    ) -> Vec<Vec<f32>> {
        self.params
            .iter()
            .map(|p| {
                let g = if p.encoder { &mut *enc } else { &mut *models };
                let v = match p.shape.len() {
                    1 => g.remove::<1>(p.id).map(host_vec),
                    2 => g.remove::<2>(p.id).map(host_vec),
                    r => unreachable!("rank-{r} parameter"),
                };
                v.unwrap_or_else(|| vec![0.0; p.data.len()])
            })
            .collect()
    }

    pub(super) fn data(&self, i: usize) -> &[f32] {
        &self.params[i].data
    }
}

/// A model layer without a norm.
fn plain(lin: Lin) -> ModelLayer {
    ModelLayer { lin, norm: None }
}

/// Which way [`Mover`] moves the values of the parameters `HostParams` lists.
#[derive(Clone, Copy)]
pub(super) enum Direction {
    /// Into `HostParams`, leaving empty placeholder tensors.
    Out,
    /// Back into new tensors, with the recorded shapes and autodiff settings.
    In,
}

pub(super) struct Mover<'a> {
    pub(super) host: &'a mut HostParams,
    pub(super) direction: Direction,
}

impl ModuleMapper for Mover<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(&i) = self.host.index.get(&id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let (p, device) = (&mut self.host.params[i], &self.host.device);
        let value = match self.direction {
            Direction::Out => {
                p.data = host_vec(tensor);
                Tensor::<D>::from_data(TensorData::new(Vec::<f32>::new(), [0; D]), device)
            }
            Direction::In => {
                let data = TensorData::new(std::mem::take(&mut p.data), p.shape.clone());
                let mut t = Tensor::<D>::from_data(data, device);
                if p.autodiff {
                    t = Tensor::from_inner(t);
                }
                if p.require_grad {
                    t = t.require_grad();
                }
                t
            }
        };
        Param::from_mapped_value(id, value, mapper)
    }
}
