//! Validation on receive: why a message was rejected, and the per-reason counters.
//!
//! Every endpoint validates every message it receives before handing it on. A rejected message
//! is dropped (it never reaches the replay buffer or the policy), counted under its kind and
//! reason, and logged with `tracing::warn!`. To keep a flood of bad messages from flooding the
//! log, a (kind, reason) pair is logged on its 1st, 2nd, 4th, 8th, … occurrence, each line with
//! the running count. Nothing in validation panics.

use core::fmt;

/// The four kinds of message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageKind {
    /// Chunk transitions, actor → learner.
    Chunk,
    /// Weights snapshots, learner → actors.
    Weights,
    /// Episode reports, actor → learner.
    EpisodeReport,
    /// Control, learner → actors.
    Control,
}

impl MessageKind {
    /// Every kind, in counter order.
    pub const ALL: [MessageKind; 4] = [
        MessageKind::Chunk,
        MessageKind::Weights,
        MessageKind::EpisodeReport,
        MessageKind::Control,
    ];

    fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            MessageKind::Chunk => "chunk",
            MessageKind::Weights => "weights",
            MessageKind::EpisodeReport => "episode report",
            MessageKind::Control => "control",
        })
    }
}

/// Why a message was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RejectReason {
    /// `protocol_version` is not [`crate::PROTOCOL_VERSION`].
    ProtocolVersion,
    /// The run tag is not this run's ([`crate::RunId::tag`]).
    RunId,
    /// The dims in the header are not the receiver's (or the latent dim of a snapshot).
    Dims,
    /// The weights layout id is not the one the actor expects.
    Layout,
    /// The slice length does not match what the header and dims imply.
    PayloadLength,
    /// A NaN or an infinity in the payload or a float field.
    NonFinite,
    /// Unknown flag bits, a boolean field that is neither 0 nor 1, or an impossible flag
    /// combination (random phase and evaluation together).
    Flags,
    /// `k_executed` is 0, larger than `k`, or smaller than `k` without the episode ending.
    KExecuted,
    /// An entry after the executed part of a short chunk is not zero (see `chunk`).
    Padding,
    /// A field holds a value outside its range (unknown phase, episode length 0, `b ≤ 0`).
    Value,
    /// A weights snapshot not newer than the one the actor holds.
    StaleVersion,
}

impl RejectReason {
    /// Every reason, in counter order.
    pub const ALL: [RejectReason; 11] = [
        RejectReason::ProtocolVersion,
        RejectReason::RunId,
        RejectReason::Dims,
        RejectReason::Layout,
        RejectReason::PayloadLength,
        RejectReason::NonFinite,
        RejectReason::Flags,
        RejectReason::KExecuted,
        RejectReason::Padding,
        RejectReason::Value,
        RejectReason::StaleVersion,
    ];

    fn index(self) -> usize {
        self as usize
    }

    /// A short lowercase name, for logs and metrics.
    pub fn name(self) -> &'static str {
        match self {
            RejectReason::ProtocolVersion => "protocol_version",
            RejectReason::RunId => "run_id",
            RejectReason::Dims => "dims",
            RejectReason::Layout => "layout",
            RejectReason::PayloadLength => "payload_length",
            RejectReason::NonFinite => "non_finite",
            RejectReason::Flags => "flags",
            RejectReason::KExecuted => "k_executed",
            RejectReason::Padding => "padding",
            RejectReason::Value => "value",
            RejectReason::StaleVersion => "stale_version",
        }
    }
}

impl fmt::Display for RejectReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One rejected message: the reason and a sentence that says what was expected and found.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub reason: RejectReason,
    pub detail: String,
}

impl Rejection {
    pub(crate) fn new(reason: RejectReason, detail: impl Into<String>) -> Self {
        Self {
            reason,
            detail: detail.into(),
        }
    }
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.reason, self.detail)
    }
}

/// Rejection counters, per message kind and reason.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RejectionCounts {
    counts: [[u64; RejectReason::ALL.len()]; MessageKind::ALL.len()],
}

impl RejectionCounts {
    /// How many messages of `kind` were rejected for `reason`.
    pub fn get(&self, kind: MessageKind, reason: RejectReason) -> u64 {
        self.counts[kind.index()][reason.index()]
    }

    /// How many messages of `kind` were rejected, for any reason.
    pub fn of_kind(&self, kind: MessageKind) -> u64 {
        self.counts[kind.index()].iter().sum()
    }

    /// All rejections.
    pub fn total(&self) -> u64 {
        self.counts.iter().flatten().sum()
    }

    /// The non-zero counters, for metrics: `(kind, reason, count)`.
    pub fn nonzero(&self) -> Vec<(MessageKind, RejectReason, u64)> {
        let mut out = Vec::new();
        for kind in MessageKind::ALL {
            for reason in RejectReason::ALL {
                let count = self.get(kind, reason);
                if count > 0 {
                    out.push((kind, reason, count));
                }
            }
        }
        out
    }

    /// Counts `rejection` and logs it (on the 1st, 2nd, 4th, … of its kind and reason).
    pub(crate) fn record(&mut self, kind: MessageKind, rejection: &Rejection, source: &str) {
        let slot = &mut self.counts[kind.index()][rejection.reason.index()];
        *slot += 1;
        if slot.is_power_of_two() {
            tracing::warn!(
                kind = %kind,
                reason = %rejection.reason,
                count = *slot,
                source,
                "rejected {kind} from {source}: {}",
                rejection.detail
            );
        }
    }
}

/// True when every value is finite. Written as a branch-free fold over blocks so that it
/// vectorises: a weights snapshot of 300k floats is checked in a few tens of microseconds.
pub fn all_finite(values: &[f32]) -> bool {
    const EXP_MASK: u32 = 0x7f80_0000;
    let mut blocks = values.chunks_exact(16);
    let mut any_bad = false;
    for block in &mut blocks {
        let mut bad = 0u32;
        for v in block {
            // A float is NaN or infinite exactly when all exponent bits are set.
            bad |= ((v.to_bits() & EXP_MASK) == EXP_MASK) as u32;
        }
        any_bad |= bad != 0;
    }
    for v in blocks.remainder() {
        any_bad |= !v.is_finite();
    }
    !any_bad
}

/// The index of the first NaN or infinity, for the rejection message (cold path).
pub(crate) fn first_non_finite(values: &[f32]) -> Option<usize> {
    values.iter().position(|v| !v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_finite_finds_every_position_and_kind() {
        let mut values = vec![1.0f32; 100];
        assert!(all_finite(&values));
        for idx in [0, 15, 16, 63, 96, 99] {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                values[idx] = bad;
                assert!(!all_finite(&values), "missed {bad} at {idx}");
                assert_eq!(first_non_finite(&values), Some(idx));
                values[idx] = 1.0;
            }
        }
        assert!(all_finite(&[
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            -0.0,
            1e-45
        ]));
    }

    #[test]
    fn counts_per_kind_and_reason() {
        let mut counts = RejectionCounts::default();
        let r = Rejection::new(RejectReason::Dims, "expected x, found y");
        counts.record(MessageKind::Chunk, &r, "test");
        counts.record(MessageKind::Chunk, &r, "test");
        counts.record(MessageKind::Weights, &r, "test");
        assert_eq!(counts.get(MessageKind::Chunk, RejectReason::Dims), 2);
        assert_eq!(counts.of_kind(MessageKind::Weights), 1);
        assert_eq!(counts.total(), 3);
        assert_eq!(counts.nonzero().len(), 2);
    }
}
