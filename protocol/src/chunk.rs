//! Chunk transitions, actor → learner: one message per executed action chunk.
//!
//! A message is a fixed [`ChunkHeader`] (the iceoryx2 user header) and an `[f32]` payload whose
//! layout is fixed by [`Dims`], in this order (docs/acr.md "Storage"):
//!
//! | part | entries | shape |
//! |---|---|---|
//! | states `s_t … s_{t+k}` | `(k+1)·obs_dim` | `[k+1, obs_dim]` |
//! | latent action `z` | `latent_dim` | `[latent_dim]` |
//! | executed chunk `c = (a_t … a_{t+k−1})` | `k·act_dim` | `[k, act_dim]` |
//! | rewards `r_t … r_{t+k−1}` | `k` | `[k]` |
//!
//! # A chunk cut short by the episode's end
//! When the episode ends after `k_executed < k` steps (`terminated` or `truncated` set), the
//! meaningful entries are:
//! - states `s_t … s_{t+k_executed}`: rows `0..=k_executed`; `s_{t+k_executed}` is the state the
//!   episode ended in (the critic bootstraps from it on truncation). Rows after it are **zero**.
//! - `z`: all of it.
//! - `c`: **all `k` actions** as the actor chose them (decoded or, in the random phase, sampled);
//!   only the first `k_executed` were executed. Keeping the whole chunk lets the representation
//!   learn from every chunk the decoder produced.
//! - rewards `r_t … r_{t+k_executed−1}`: the first `k_executed`; the rest are **zero**.
//!
//! The receiver checks all of it: every entry finite, the zero padding zero, `1 ≤ k_executed ≤
//! k`, and `k_executed < k` only with `terminated` or `truncated` set.
//!
//! # Deviations and decisions
//! - The run id travels as its 64-bit tag ([`crate::RunId::tag`]) to keep the header fixed-size.
//! - Each actor numbers its chunks with `seq` (from 0, per actor process); the learner counts
//!   gaps, which must stay 0 because the chunk service never drops (backpressure).
//! - The payload length is not in the header: it is the slice length, checked against
//!   [`Dims::chunk_payload_len`].

use core::fmt;
use core::ops::{BitOr, BitOrAssign, Range};

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::PROTOCOL_VERSION;
use crate::error::ProtocolError;
use crate::ids::{ActorId, EpisodeId, PolicyVersion};
use crate::validate::{RejectReason, Rejection, all_finite, first_non_finite};

/// The sizes that fix a chunk's payload layout. Part of every chunk header, so a learner and an
/// actor configured for different tasks reject each other's messages.
#[repr(C)]
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend, Serialize, Deserialize,
)]
#[type_name("acr.Dims.v1")]
pub struct Dims {
    /// State dimension (`s_t ∈ R^obs_dim`).
    pub obs_dim: u32,
    /// Action dimension (`a_t ∈ R^act_dim`).
    pub act_dim: u32,
    /// Latent action dimension (`z ∈ R^latent_dim`).
    pub latent_dim: u32,
    /// Chunk length `k`.
    pub k: u32,
}

impl Dims {
    /// Upper bounds, far above the nine tasks (largest: obs 27, act 8, k 8), that keep a
    /// corrupted header from implying an absurd payload.
    pub const MAX_OBS_DIM: u32 = 4096;
    pub const MAX_ACT_DIM: u32 = 256;
    pub const MAX_LATENT_DIM: u32 = 256;
    pub const MAX_K: u32 = 64;

    /// Checked constructor: every size in `1..=MAX_*`.
    pub fn new(obs_dim: u32, act_dim: u32, latent_dim: u32, k: u32) -> Result<Self, ProtocolError> {
        let dims = Self {
            obs_dim,
            act_dim,
            latent_dim,
            k,
        };
        dims.check()?;
        Ok(dims)
    }

    /// The range check of [`Dims::new`], for dims that came from a config file.
    pub fn check(&self) -> Result<(), ProtocolError> {
        let fields = [
            ("dims.obs_dim", self.obs_dim, Self::MAX_OBS_DIM),
            ("dims.act_dim", self.act_dim, Self::MAX_ACT_DIM),
            ("dims.latent_dim", self.latent_dim, Self::MAX_LATENT_DIM),
            ("dims.k", self.k, Self::MAX_K),
        ];
        for (field, value, max) in fields {
            if value == 0 || value > max {
                return Err(ProtocolError::InvalidConfig {
                    field,
                    expected: format!("1..={max}"),
                    found: value.to_string(),
                });
            }
        }
        Ok(())
    }

    /// The number of floats in a chunk payload: `(k+1)·obs_dim + latent_dim + k·act_dim + k`.
    /// The one place this is computed.
    pub const fn chunk_payload_len(&self) -> usize {
        let (obs, act, latent, k) = (
            self.obs_dim as usize,
            self.act_dim as usize,
            self.latent_dim as usize,
            self.k as usize,
        );
        (k + 1) * obs + latent + k * act + k
    }

    /// Where `s_t … s_{t+k}` lie in the payload. Shape `[k+1, obs_dim]`.
    pub const fn states_range(&self) -> Range<usize> {
        0..(self.k as usize + 1) * self.obs_dim as usize
    }

    /// Where `z` lies in the payload. Shape `[latent_dim]`.
    pub const fn latent_range(&self) -> Range<usize> {
        let start = self.states_range().end;
        start..start + self.latent_dim as usize
    }

    /// Where the chunk `c` lies in the payload. Shape `[k, act_dim]`.
    pub const fn actions_range(&self) -> Range<usize> {
        let start = self.latent_range().end;
        start..start + self.k as usize * self.act_dim as usize
    }

    /// Where `r_t … r_{t+k−1}` lie in the payload. Shape `[k]`.
    pub const fn rewards_range(&self) -> Range<usize> {
        let start = self.actions_range().end;
        start..start + self.k as usize
    }
}

impl fmt::Display for Dims {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "obs_dim {} act_dim {} latent_dim {} k {}",
            self.obs_dim, self.act_dim, self.latent_dim, self.k
        )
    }
}

/// The flags of a chunk, a bit set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ChunkFlags(u32);

impl ChunkFlags {
    /// The episode ended in a terminal state inside (or at the end of) this chunk: no bootstrap.
    pub const TERMINATED: ChunkFlags = ChunkFlags(1);
    /// The episode was cut by the time limit inside (or at the end of) this chunk: bootstrap.
    pub const TRUNCATED: ChunkFlags = ChunkFlags(1 << 1);
    /// The chunk was sampled uniformly at random (stage 1, `D_r`), not by the policy.
    pub const RANDOM_PHASE: ChunkFlags = ChunkFlags(1 << 2);
    /// The chunk comes from an evaluation episode (no exploration noise).
    pub const EVALUATION: ChunkFlags = ChunkFlags(1 << 3);
    /// No flag.
    pub const NONE: ChunkFlags = ChunkFlags(0);

    const KNOWN_BITS: u32 = 0b1111;

    /// The raw bits, as carried in [`ChunkHeader::flags`].
    pub const fn bits(self) -> u32 {
        self.0
    }

    /// The flags from raw bits; `None` if an unknown bit is set.
    pub const fn from_bits(bits: u32) -> Option<Self> {
        if bits & !Self::KNOWN_BITS == 0 {
            Some(Self(bits))
        } else {
            None
        }
    }

    /// True if every flag of `other` is set.
    pub const fn contains(self, other: ChunkFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// True if the episode ended in this chunk.
    pub const fn episode_ended(self) -> bool {
        self.0 & (Self::TERMINATED.0 | Self::TRUNCATED.0) != 0
    }
}

impl BitOr for ChunkFlags {
    type Output = ChunkFlags;
    fn bitor(self, rhs: Self) -> Self {
        ChunkFlags(self.0 | rhs.0)
    }
}

impl BitOrAssign for ChunkFlags {
    fn bitor_assign(&mut self, rhs: Self) {
        self.0 |= rhs.0;
    }
}

/// The fixed header of a chunk transition (the iceoryx2 user header of the chunk service).
/// 72 bytes, no implicit padding.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("acr.ChunkHeader.v1")]
pub struct ChunkHeader {
    /// [`crate::PROTOCOL_VERSION`] of the sender.
    pub protocol_version: u32,
    /// [`ChunkFlags`] bits.
    pub flags: u32,
    /// [`crate::RunId::tag`] of the sender's run.
    pub run_tag: u64,
    /// Per-actor sequence number, from 0, raised by one per chunk sent.
    pub seq: u64,
    /// The episode this chunk belongs to.
    pub episode_id: u64,
    /// The [`PolicyVersion`] the actor acted with.
    pub policy_version: u64,
    /// The sending actor.
    pub actor_id: u32,
    /// The environment inside the actor.
    pub env_idx: u32,
    /// The index of this chunk in its episode, from 0.
    pub chunk_idx: u32,
    /// How many of the `k` actions were executed (`1..=k`).
    pub k_executed: u32,
    /// The sizes the payload was laid out with.
    pub dims: Dims,
}

impl ChunkHeader {
    /// The flags, with unknown bits dropped (a validated header has none).
    pub fn chunk_flags(&self) -> ChunkFlags {
        ChunkFlags(self.flags & ChunkFlags::KNOWN_BITS)
    }
}

/// What an actor says about one chunk; the endpoint adds run, actor, sequence number, dims and
/// protocol version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkMeta {
    pub env_idx: u32,
    pub episode_id: EpisodeId,
    pub chunk_idx: u32,
    pub policy_version: PolicyVersion,
    /// `1..=k`; below `k` only when `flags` has [`ChunkFlags::TERMINATED`] or
    /// [`ChunkFlags::TRUNCATED`].
    pub k_executed: u32,
    pub flags: ChunkFlags,
}

/// Checks a received chunk against the receiver's run and dims. The order of the checks is the
/// order of trust: version and run first (a foreign message says nothing else reliably), then
/// layout, then values.
pub fn validate_chunk(
    header: &ChunkHeader,
    payload: &[f32],
    expected_dims: &Dims,
    run_tag: u64,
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
    if header.dims != *expected_dims {
        return Err(Rejection::new(
            RejectReason::Dims,
            format!("expected dims {expected_dims}, found {}", header.dims),
        ));
    }
    let expected_len = expected_dims.chunk_payload_len();
    if payload.len() != expected_len {
        return Err(Rejection::new(
            RejectReason::PayloadLength,
            format!(
                "expected a payload of {expected_len} floats for {expected_dims}, found {}",
                payload.len()
            ),
        ));
    }
    let Some(flags) = ChunkFlags::from_bits(header.flags) else {
        return Err(Rejection::new(
            RejectReason::Flags,
            format!(
                "expected flag bits within {:#b}, found {:#b}",
                ChunkFlags::KNOWN_BITS,
                header.flags
            ),
        ));
    };
    if flags.contains(ChunkFlags::RANDOM_PHASE) && flags.contains(ChunkFlags::EVALUATION) {
        return Err(Rejection::new(
            RejectReason::Flags,
            "expected at most one of random_phase and evaluation, found both",
        ));
    }
    let k = expected_dims.k;
    if header.k_executed == 0 || header.k_executed > k {
        return Err(Rejection::new(
            RejectReason::KExecuted,
            format!(
                "expected k_executed in 1..={k}, found {}",
                header.k_executed
            ),
        ));
    }
    if header.k_executed < k && !flags.episode_ended() {
        return Err(Rejection::new(
            RejectReason::KExecuted,
            format!(
                "expected k_executed {k} or terminated/truncated set, found k_executed {} with neither",
                header.k_executed
            ),
        ));
    }
    if !all_finite(payload) {
        let idx = first_non_finite(payload).unwrap_or(0);
        return Err(Rejection::new(
            RejectReason::NonFinite,
            format!(
                "expected finite values, found {} at payload index {idx} ({})",
                payload[idx],
                payload_part(expected_dims, idx)
            ),
        ));
    }
    // Zero padding after the executed part (module docs).
    let kx = header.k_executed as usize;
    let obs = expected_dims.obs_dim as usize;
    let states = &payload[expected_dims.states_range()];
    let rewards = &payload[expected_dims.rewards_range()];
    let state_padding = &states[(kx + 1) * obs..];
    let reward_padding = &rewards[kx..];
    if let Some(pos) = state_padding.iter().position(|v| *v != 0.0) {
        return Err(Rejection::new(
            RejectReason::Padding,
            format!(
                "expected zeros in states after s_(t+{kx}), found {} at state row {} column {}",
                state_padding[pos],
                kx + 1 + pos / obs,
                pos % obs
            ),
        ));
    }
    if let Some(pos) = reward_padding.iter().position(|v| *v != 0.0) {
        return Err(Rejection::new(
            RejectReason::Padding,
            format!(
                "expected zeros in rewards after r_(t+{}), found {} at reward {}",
                kx - 1,
                reward_padding[pos],
                kx + pos
            ),
        ));
    }
    Ok(())
}

/// Names the part of the payload an index falls in, for rejection messages.
fn payload_part(dims: &Dims, idx: usize) -> String {
    let obs = dims.obs_dim as usize;
    let act = dims.act_dim as usize;
    if dims.states_range().contains(&idx) {
        format!("state row {} column {}", idx / obs, idx % obs)
    } else if dims.latent_range().contains(&idx) {
        format!("z[{}]", idx - dims.latent_range().start)
    } else if dims.actions_range().contains(&idx) {
        let i = idx - dims.actions_range().start;
        format!("action {} column {}", i / act, i % act)
    } else {
        format!("reward {}", idx - dims.rewards_range().start)
    }
}

/// A read-only view of a chunk: header and payload, split along [`Dims`].
#[derive(Debug, Clone, Copy)]
pub struct ChunkRef<'a> {
    header: &'a ChunkHeader,
    payload: &'a [f32],
}

impl<'a> ChunkRef<'a> {
    /// A view over a header and payload that passed [`validate_chunk`] (the slicing below
    /// relies on it; an unvalidated pair may panic on a short payload).
    pub fn new(header: &'a ChunkHeader, payload: &'a [f32]) -> Self {
        Self { header, payload }
    }

    /// The raw header.
    pub fn header(&self) -> &'a ChunkHeader {
        self.header
    }

    /// The whole payload. Shape `[chunk_payload_len]`.
    pub fn payload(&self) -> &'a [f32] {
        self.payload
    }

    pub fn dims(&self) -> Dims {
        self.header.dims
    }

    pub fn actor_id(&self) -> ActorId {
        ActorId(self.header.actor_id)
    }

    pub fn env_idx(&self) -> u32 {
        self.header.env_idx
    }

    pub fn episode_id(&self) -> EpisodeId {
        EpisodeId(self.header.episode_id)
    }

    pub fn chunk_idx(&self) -> u32 {
        self.header.chunk_idx
    }

    pub fn seq(&self) -> u64 {
        self.header.seq
    }

    pub fn policy_version(&self) -> PolicyVersion {
        PolicyVersion(self.header.policy_version)
    }

    pub fn k_executed(&self) -> u32 {
        self.header.k_executed
    }

    pub fn flags(&self) -> ChunkFlags {
        self.header.chunk_flags()
    }

    /// `s_t … s_{t+k}`; rows after `k_executed` are zero. Shape `[k+1, obs_dim]`.
    pub fn states(&self) -> &'a [f32] {
        &self.payload[self.header.dims.states_range()]
    }

    /// `s_{t+j}` for `j ≤ k_executed`. Shape `[obs_dim]`.
    pub fn state(&self, j: usize) -> &'a [f32] {
        let obs = self.header.dims.obs_dim as usize;
        &self.states()[j * obs..(j + 1) * obs]
    }

    /// `s_{t+k_executed}`, the state after the executed part. Shape `[obs_dim]`.
    pub fn last_state(&self) -> &'a [f32] {
        self.state(self.header.k_executed as usize)
    }

    /// The latent action `z`. Shape `[latent_dim]`.
    pub fn latent(&self) -> &'a [f32] {
        &self.payload[self.header.dims.latent_range()]
    }

    /// The whole chunk `c` (all `k` actions; the first `k_executed` were executed).
    /// Shape `[k, act_dim]`.
    pub fn actions(&self) -> &'a [f32] {
        &self.payload[self.header.dims.actions_range()]
    }

    /// `r_t … r_{t+k−1}`; entries from `k_executed` on are zero. Shape `[k]`.
    pub fn rewards(&self) -> &'a [f32] {
        &self.payload[self.header.dims.rewards_range()]
    }

    /// The rewards of the executed steps. Shape `[k_executed]`.
    pub fn executed_rewards(&self) -> &'a [f32] {
        &self.rewards()[..self.header.k_executed as usize]
    }
}

/// A writable view of a chunk payload, split along [`Dims`]. The payload starts zeroed, so an
/// actor that writes only the executed part of a short chunk leaves valid padding.
#[derive(Debug)]
pub struct ChunkMut<'a> {
    dims: Dims,
    payload: &'a mut [f32],
}

impl<'a> ChunkMut<'a> {
    /// A writer over `payload`, which must hold [`Dims::chunk_payload_len`] floats.
    pub fn new(dims: Dims, payload: &'a mut [f32]) -> Result<Self, ProtocolError> {
        if payload.len() != dims.chunk_payload_len() {
            return Err(ProtocolError::InvalidOutgoing {
                message: "chunk",
                field: "payload",
                expected: format!("{} floats for {dims}", dims.chunk_payload_len()),
                found: payload.len().to_string(),
            });
        }
        Ok(Self { dims, payload })
    }

    /// The whole payload. Shape `[chunk_payload_len]`.
    pub fn payload_mut(&mut self) -> &mut [f32] {
        self.payload
    }

    /// `s_t … s_{t+k}`. Shape `[k+1, obs_dim]`.
    pub fn states_mut(&mut self) -> &mut [f32] {
        &mut self.payload[self.dims.states_range()]
    }

    /// `s_{t+j}`. Shape `[obs_dim]`.
    pub fn state_mut(&mut self, j: usize) -> &mut [f32] {
        let obs = self.dims.obs_dim as usize;
        &mut self.states_mut()[j * obs..(j + 1) * obs]
    }

    /// `z`. Shape `[latent_dim]`.
    pub fn latent_mut(&mut self) -> &mut [f32] {
        &mut self.payload[self.dims.latent_range()]
    }

    /// `c`. Shape `[k, act_dim]`.
    pub fn actions_mut(&mut self) -> &mut [f32] {
        &mut self.payload[self.dims.actions_range()]
    }

    /// `r_t … r_{t+k−1}`. Shape `[k]`.
    pub fn rewards_mut(&mut self) -> &mut [f32] {
        &mut self.payload[self.dims.rewards_range()]
    }
}

/// Builds the header an endpoint sends for `meta`, checking the fields the receiver would
/// reject so that an actor learns of its own bug at the source.
pub(crate) fn outgoing_header(
    meta: &ChunkMeta,
    dims: &Dims,
    run_tag: u64,
    actor_id: ActorId,
    seq: u64,
) -> Result<ChunkHeader, ProtocolError> {
    let invalid =
        |field: &'static str, expected: String, found: String| ProtocolError::InvalidOutgoing {
            message: "chunk",
            field,
            expected,
            found,
        };
    if meta.k_executed == 0 || meta.k_executed > dims.k {
        return Err(invalid(
            "k_executed",
            format!("1..={}", dims.k),
            meta.k_executed.to_string(),
        ));
    }
    if meta.k_executed < dims.k && !meta.flags.episode_ended() {
        return Err(invalid(
            "k_executed",
            format!("{} unless terminated or truncated is set", dims.k),
            meta.k_executed.to_string(),
        ));
    }
    if meta.flags.contains(ChunkFlags::RANDOM_PHASE) && meta.flags.contains(ChunkFlags::EVALUATION)
    {
        return Err(invalid(
            "flags",
            "at most one of random_phase and evaluation".into(),
            "both".into(),
        ));
    }
    Ok(ChunkHeader {
        protocol_version: PROTOCOL_VERSION,
        flags: meta.flags.bits(),
        run_tag,
        seq,
        episode_id: meta.episode_id.0,
        policy_version: meta.policy_version.0,
        actor_id: actor_id.0,
        env_idx: meta.env_idx,
        chunk_idx: meta.chunk_idx,
        k_executed: meta.k_executed,
        dims: *dims,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const RUN_TAG: u64 = 0xabcdef;

    fn pusher() -> Dims {
        Dims::new(23, 7, 7, 4).unwrap()
    }

    /// Fills a payload with distinct values per part so that a misplaced range shows.
    fn packed(dims: Dims, k_executed: u32, flags: ChunkFlags) -> (ChunkHeader, Vec<f32>) {
        let meta = ChunkMeta {
            env_idx: 3,
            episode_id: EpisodeId(11),
            chunk_idx: 5,
            policy_version: PolicyVersion(9),
            k_executed,
            flags,
        };
        let header = outgoing_header(&meta, &dims, RUN_TAG, ActorId(2), 42).unwrap();
        let mut payload = vec![0.0; dims.chunk_payload_len()];
        let mut w = ChunkMut::new(dims, &mut payload).unwrap();
        for j in 0..=k_executed as usize {
            for (c, v) in w.state_mut(j).iter_mut().enumerate() {
                *v = 100.0 * j as f32 + c as f32;
            }
        }
        for (i, v) in w.latent_mut().iter_mut().enumerate() {
            *v = -(i as f32) - 0.5;
        }
        for (i, v) in w.actions_mut().iter_mut().enumerate() {
            *v = 0.01 * i as f32;
        }
        for (i, v) in w.rewards_mut()[..k_executed as usize]
            .iter_mut()
            .enumerate()
        {
            *v = 1000.0 + i as f32;
        }
        (header, payload)
    }

    #[test]
    fn payload_len_and_ranges_tile_the_payload() {
        let d = pusher();
        // (4+1)·23 + 7 + 4·7 + 4 = 115 + 7 + 28 + 4
        assert_eq!(d.chunk_payload_len(), 154);
        assert_eq!(d.states_range(), 0..115);
        assert_eq!(d.latent_range(), 115..122);
        assert_eq!(d.actions_range(), 122..150);
        assert_eq!(d.rewards_range(), 150..154);
        assert_eq!(core::mem::size_of::<ChunkHeader>(), 72);
    }

    #[test]
    fn dims_out_of_range_are_errors_naming_the_field() {
        let err = Dims::new(23, 0, 7, 4).unwrap_err().to_string();
        assert!(
            err.contains("dims.act_dim") && err.contains("found 0"),
            "{err}"
        );
        assert!(Dims::new(23, 7, 7, Dims::MAX_K + 1).is_err());
    }

    #[test]
    fn pack_unpack_round_trip_full_chunk() {
        let d = pusher();
        let (header, payload) = packed(d, 4, ChunkFlags::NONE);
        validate_chunk(&header, &payload, &d, RUN_TAG).unwrap();
        let view = ChunkRef::new(&header, &payload);
        assert_eq!(view.actor_id(), ActorId(2));
        assert_eq!(view.env_idx(), 3);
        assert_eq!(view.episode_id(), EpisodeId(11));
        assert_eq!(view.chunk_idx(), 5);
        assert_eq!(view.seq(), 42);
        assert_eq!(view.policy_version(), PolicyVersion(9));
        assert_eq!(view.k_executed(), 4);
        assert_eq!(view.state(0)[0], 0.0);
        assert_eq!(view.state(4)[22], 422.0);
        assert_eq!(view.last_state(), view.state(4));
        assert_eq!(view.latent()[6], -6.5);
        assert_eq!(view.actions().len(), 28);
        assert_eq!(view.actions()[27], 0.01 * 27.0);
        assert_eq!(view.rewards(), &[1000.0, 1001.0, 1002.0, 1003.0]);
    }

    #[test]
    fn pack_unpack_round_trip_short_chunk() {
        let d = Dims::new(17, 7, 7, 8).unwrap();
        let flags = ChunkFlags::TRUNCATED | ChunkFlags::RANDOM_PHASE;
        let (header, payload) = packed(d, 4, flags);
        validate_chunk(&header, &payload, &d, RUN_TAG).unwrap();
        let view = ChunkRef::new(&header, &payload);
        assert_eq!(view.flags(), flags);
        assert_eq!(view.last_state(), view.state(4));
        assert_eq!(view.last_state()[1], 401.0);
        assert_eq!(view.executed_rewards(), &[1000.0, 1001.0, 1002.0, 1003.0]);
        assert!(view.state(5).iter().all(|v| *v == 0.0));
        assert_eq!(&view.rewards()[4..], &[0.0; 4]);
    }

    fn reason(header: &ChunkHeader, payload: &[f32], dims: &Dims) -> RejectReason {
        validate_chunk(header, payload, dims, RUN_TAG)
            .unwrap_err()
            .reason
    }

    #[test]
    fn every_corruption_is_rejected_with_its_reason() {
        let d = pusher();
        let (good, payload) = packed(d, 4, ChunkFlags::NONE);

        let mut h = good;
        h.protocol_version = PROTOCOL_VERSION + 1;
        assert_eq!(reason(&h, &payload, &d), RejectReason::ProtocolVersion);

        let mut h = good;
        h.run_tag ^= 1;
        assert_eq!(reason(&h, &payload, &d), RejectReason::RunId);

        let mut h = good;
        h.dims.obs_dim = 17;
        assert_eq!(reason(&h, &payload, &d), RejectReason::Dims);

        assert_eq!(
            reason(&good, &payload[..153], &d),
            RejectReason::PayloadLength
        );

        let mut h = good;
        h.flags = 1 << 7;
        assert_eq!(reason(&h, &payload, &d), RejectReason::Flags);
        h.flags = (ChunkFlags::RANDOM_PHASE | ChunkFlags::EVALUATION).bits();
        assert_eq!(reason(&h, &payload, &d), RejectReason::Flags);

        let mut h = good;
        h.k_executed = 0;
        assert_eq!(reason(&h, &payload, &d), RejectReason::KExecuted);
        h.k_executed = 5;
        assert_eq!(reason(&h, &payload, &d), RejectReason::KExecuted);
        h.k_executed = 3; // short without the episode ending
        assert_eq!(reason(&h, &payload, &d), RejectReason::KExecuted);

        for idx in [0, 116, 130, 153] {
            let mut bad = payload.clone();
            bad[idx] = f32::NAN;
            assert_eq!(
                reason(&good, &bad, &d),
                RejectReason::NonFinite,
                "index {idx}"
            );
            bad[idx] = f32::NEG_INFINITY;
            let rejection = validate_chunk(&good, &bad, &d, RUN_TAG).unwrap_err();
            assert_eq!(rejection.reason, RejectReason::NonFinite);
            assert!(
                rejection.detail.contains(&format!("index {idx}")),
                "{rejection}"
            );
        }

        // A short chunk whose padding is not zero.
        let (short, mut short_payload) = packed(d, 2, ChunkFlags::TERMINATED);
        validate_chunk(&short, &short_payload, &d, RUN_TAG).unwrap();
        short_payload[d.states_range().start + 3 * 23 + 1] = 0.5;
        assert_eq!(reason(&short, &short_payload, &d), RejectReason::Padding);
        let (short, mut short_payload) = packed(d, 2, ChunkFlags::TERMINATED);
        short_payload[d.rewards_range().start + 3] = 0.5;
        assert_eq!(reason(&short, &short_payload, &d), RejectReason::Padding);
    }

    #[test]
    fn outgoing_header_refuses_what_the_learner_would_reject() {
        let d = pusher();
        let mut meta = ChunkMeta {
            env_idx: 0,
            episode_id: EpisodeId(0),
            chunk_idx: 0,
            policy_version: PolicyVersion::RANDOM,
            k_executed: 3,
            flags: ChunkFlags::NONE,
        };
        let err = outgoing_header(&meta, &d, 1, ActorId(0), 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("k_executed"), "{err}");
        meta.flags = ChunkFlags::TERMINATED;
        assert!(outgoing_header(&meta, &d, 1, ActorId(0), 0).is_ok());
        meta.k_executed = 0;
        assert!(outgoing_header(&meta, &d, 1, ActorId(0), 0).is_err());
    }
}
