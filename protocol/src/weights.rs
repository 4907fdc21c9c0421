//! Weights snapshots, learner → actors: a [`WeightsHeader`] and an `[f32]` slice.
//!
//! The float layout inside the slice (policy, decoder, `μ`, `σ`) is [`crate::snapshot`]'s; this
//! module only carries it and checks what the header promises. The service keeps a history of
//! one with safe overflow, so an actor that joins late or reads slowly always gets the newest
//! snapshot, and the learner never waits for an actor.

use iceoryx2::prelude::ZeroCopySend;

use crate::PROTOCOL_VERSION;
use crate::ids::{LayoutId, RepresentationVersion, WeightsVersion};
use crate::validate::{RejectReason, Rejection, all_finite, first_non_finite};

/// The header of a weights snapshot (the iceoryx2 user header of the weights service).
/// 56 bytes, no implicit padding.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("acr.WeightsHeader.v1")]
pub struct WeightsHeader {
    /// [`crate::PROTOCOL_VERSION`] of the learner.
    pub protocol_version: u32,
    /// The latent dimension the policy and decoder were built for.
    pub latent_dim: u32,
    /// [`crate::RunId::tag`] of the learner's run.
    pub run_tag: u64,
    /// [`WeightsVersion`], rising with every publish.
    pub weights_version: u64,
    /// [`RepresentationVersion`], rising with every periodic representation update.
    pub representation_version: u64,
    /// [`LayoutId`] of the flat layout ([`crate::snapshot`]).
    pub layout_id: u64,
    /// The number of floats in the slice (repeated here so that a truncated slice is caught).
    pub payload_len: u64,
    /// The latent action bound `b` (policy output `b · tanh(·)`, docs/acr.md stage 2).
    pub b: f32,
    /// Zero; room for a later field without changing the size.
    pub reserved: u32,
}

/// What the learner says about one snapshot; the endpoint adds the protocol version, run tag and
/// payload length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightsMeta {
    pub weights_version: WeightsVersion,
    pub representation_version: RepresentationVersion,
    pub layout_id: LayoutId,
    pub latent_dim: u32,
    pub b: f32,
}

impl WeightsHeader {
    /// The typed fields.
    pub fn meta(&self) -> WeightsMeta {
        WeightsMeta {
            weights_version: WeightsVersion(self.weights_version),
            representation_version: RepresentationVersion(self.representation_version),
            layout_id: LayoutId(self.layout_id),
            latent_dim: self.latent_dim,
            b: self.b,
        }
    }
}

/// What an actor expects of a snapshot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightsSpec {
    /// The layout the actor's forward pass reads ([`crate::snapshot`]).
    pub layout_id: LayoutId,
    /// The exact number of floats of that layout.
    pub len: usize,
}

/// Checks a received snapshot. `newest_held` is the version the actor already holds (if any):
/// a snapshot not newer than it is rejected as stale.
pub fn validate_weights(
    header: &WeightsHeader,
    payload: &[f32],
    spec: &WeightsSpec,
    latent_dim: u32,
    run_tag: u64,
    newest_held: Option<WeightsVersion>,
) -> Result<(), Rejection> {
    if header.protocol_version != PROTOCOL_VERSION {
        return Err(Rejection::new(
            RejectReason::ProtocolVersion,
            format!(
                "expected protocol_version {PROTOCOL_VERSION}, found {}",
                header.protocol_version
            ),
        ));
    }
    if header.run_tag != run_tag {
        return Err(Rejection::new(
            RejectReason::RunId,
            format!("expected run_tag {run_tag:#x}, found {:#x}", header.run_tag),
        ));
    }
    if header.latent_dim != latent_dim {
        return Err(Rejection::new(
            RejectReason::Dims,
            format!(
                "expected latent_dim {latent_dim}, found {}",
                header.latent_dim
            ),
        ));
    }
    if header.layout_id != spec.layout_id.0 {
        return Err(Rejection::new(
            RejectReason::Layout,
            format!(
                "expected layout_id {:#x}, found {:#x}",
                spec.layout_id.0, header.layout_id
            ),
        ));
    }
    if header.payload_len != payload.len() as u64 || payload.len() != spec.len {
        return Err(Rejection::new(
            RejectReason::PayloadLength,
            format!(
                "expected {} floats for layout {:#x}, found a header saying {} and a slice of {}",
                spec.len,
                spec.layout_id.0,
                header.payload_len,
                payload.len()
            ),
        ));
    }
    if header.reserved != 0 {
        return Err(Rejection::new(
            RejectReason::Value,
            format!("expected reserved 0, found {}", header.reserved),
        ));
    }
    if !header.b.is_finite() {
        return Err(Rejection::new(
            RejectReason::NonFinite,
            format!("expected a finite b, found {}", header.b),
        ));
    }
    if header.b <= 0.0 {
        return Err(Rejection::new(
            RejectReason::Value,
            format!("expected b > 0, found {}", header.b),
        ));
    }
    if header.weights_version == 0 {
        return Err(Rejection::new(
            RejectReason::Value,
            "expected weights_version ≥ 1, found 0",
        ));
    }
    if let Some(held) = newest_held
        && header.weights_version <= held.0
    {
        return Err(Rejection::new(
            RejectReason::StaleVersion,
            format!(
                "expected a weights_version above the held {}, found {}",
                held.0, header.weights_version
            ),
        ));
    }
    if !all_finite(payload) {
        let idx = first_non_finite(payload).unwrap_or(0);
        return Err(Rejection::new(
            RejectReason::NonFinite,
            format!(
                "expected finite weights, found {} at index {idx}",
                payload[idx]
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good(len: usize) -> (WeightsHeader, Vec<f32>, WeightsSpec) {
        let header = WeightsHeader {
            protocol_version: PROTOCOL_VERSION,
            latent_dim: 7,
            run_tag: 5,
            weights_version: 3,
            representation_version: 1,
            layout_id: 0x77,
            payload_len: len as u64,
            b: 1.5,
            reserved: 0,
        };
        let payload: Vec<f32> = (0..len).map(|i| i as f32 * 1e-3).collect();
        let spec = WeightsSpec {
            layout_id: LayoutId(0x77),
            len,
        };
        (header, payload, spec)
    }

    fn reason(h: &WeightsHeader, p: &[f32], s: &WeightsSpec, held: Option<u64>) -> RejectReason {
        validate_weights(h, p, s, 7, 5, held.map(WeightsVersion))
            .unwrap_err()
            .reason
    }

    #[test]
    fn header_round_trip_and_size() {
        let (h, p, s) = good(1000);
        validate_weights(&h, &p, &s, 7, 5, Some(WeightsVersion(2))).unwrap();
        let meta = h.meta();
        assert_eq!(meta.weights_version, WeightsVersion(3));
        assert_eq!(meta.layout_id, LayoutId(0x77));
        assert_eq!(core::mem::size_of::<WeightsHeader>(), 56);
    }

    #[test]
    fn every_corruption_is_rejected_with_its_reason() {
        let (h, p, s) = good(1000);
        let mut x = h;
        x.protocol_version = 0;
        assert_eq!(reason(&x, &p, &s, None), RejectReason::ProtocolVersion);
        let mut x = h;
        x.run_tag = 6;
        assert_eq!(reason(&x, &p, &s, None), RejectReason::RunId);
        let mut x = h;
        x.latent_dim = 8;
        assert_eq!(reason(&x, &p, &s, None), RejectReason::Dims);
        let mut x = h;
        x.layout_id = 0x78;
        assert_eq!(reason(&x, &p, &s, None), RejectReason::Layout);
        assert_eq!(reason(&h, &p[..999], &s, None), RejectReason::PayloadLength);
        let mut x = h;
        x.payload_len = 999;
        assert_eq!(reason(&x, &p, &s, None), RejectReason::PayloadLength);
        let mut x = h;
        x.b = f32::NAN;
        assert_eq!(reason(&x, &p, &s, None), RejectReason::NonFinite);
        x.b = 0.0;
        assert_eq!(reason(&x, &p, &s, None), RejectReason::Value);
        assert_eq!(reason(&h, &p, &s, Some(3)), RejectReason::StaleVersion);
        let mut bad = p.clone();
        bad[517] = f32::INFINITY;
        assert_eq!(reason(&h, &bad, &s, None), RejectReason::NonFinite);
    }
}
