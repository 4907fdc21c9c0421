//! The two small fixed-size messages: episode reports (actor → learner) and control
//! (learner → actors).
//!
//! # Deviations and decisions
//! - Control is a *state*, not a command stream: each message carries the whole wanted state
//!   (phase, paused, shutdown) with a rising `seq`. The control service keeps a history of one
//!   with safe overflow, so an actor that joins late gets the current state, and a slow actor
//!   that misses intermediate messages still ends in the right state.
//! - Booleans travel as `u32` 0/1 and are validated: reading shared memory as `bool` would be
//!   undefined behaviour for any other byte.

use iceoryx2::prelude::ZeroCopySend;

use crate::PROTOCOL_VERSION;
use crate::error::ProtocolError;
use crate::ids::{ActorId, EpisodeId, PolicyVersion};
use crate::validate::{RejectReason, Rejection};

/// What the actors should be doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Phase {
    /// Stage 1: uniform random chunks into `D_r`.
    #[default]
    Random,
    /// Stage 2: act with the latest policy snapshot and exploration noise.
    Policy,
    /// Evaluation episodes: the policy without noise; chunks flagged as evaluation.
    Evaluate,
}

impl Phase {
    fn to_wire(self) -> u32 {
        match self {
            Phase::Random => 0,
            Phase::Policy => 1,
            Phase::Evaluate => 2,
        }
    }

    fn from_wire(value: u32) -> Option<Self> {
        match value {
            0 => Some(Phase::Random),
            1 => Some(Phase::Policy),
            2 => Some(Phase::Evaluate),
            _ => None,
        }
    }
}

/// The control state the learner wants the actors in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Control {
    /// Rising with every control message the learner publishes (the endpoint sets it).
    pub seq: u64,
    pub phase: Phase,
    /// Stop stepping environments until a control with `paused == false` arrives.
    pub paused: bool,
    /// Finish and exit.
    pub shutdown: bool,
}

/// The wire form of [`Control`]. 32 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("acr.ControlMessage.v1")]
pub struct ControlMessage {
    pub protocol_version: u32,
    pub phase: u32,
    pub run_tag: u64,
    pub seq: u64,
    pub paused: u32,
    pub shutdown: u32,
}

impl ControlMessage {
    pub(crate) fn from_control(control: &Control, run_tag: u64) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            phase: control.phase.to_wire(),
            run_tag,
            seq: control.seq,
            paused: control.paused as u32,
            shutdown: control.shutdown as u32,
        }
    }

    /// Validates and converts to [`Control`].
    pub fn to_control(&self, run_tag: u64) -> Result<Control, Rejection> {
        check_common(self.protocol_version, self.run_tag, run_tag)?;
        let Some(phase) = Phase::from_wire(self.phase) else {
            return Err(Rejection::new(
                RejectReason::Value,
                format!(
                    "expected phase 0 (random), 1 (policy) or 2 (evaluate), found {}",
                    self.phase
                ),
            ));
        };
        let paused = wire_bool("paused", self.paused)?;
        let shutdown = wire_bool("shutdown", self.shutdown)?;
        Ok(Control {
            seq: self.seq,
            phase,
            paused,
            shutdown,
        })
    }
}

/// The end of one episode, as an actor saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeReport {
    pub actor_id: ActorId,
    pub env_idx: u32,
    pub episode_id: EpisodeId,
    /// The weights version the episode was (last) acted with.
    pub policy_version: PolicyVersion,
    /// The undiscounted sum of rewards.
    pub episode_return: f64,
    /// Environment steps in the episode (≥ 1).
    pub length: u64,
    /// An evaluation episode (no exploration noise).
    pub evaluation: bool,
}

/// The wire form of [`EpisodeReport`]. 56 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("acr.EpisodeReportMessage.v1")]
pub struct EpisodeReportMessage {
    pub protocol_version: u32,
    pub actor_id: u32,
    pub run_tag: u64,
    pub episode_id: u64,
    pub policy_version: u64,
    pub episode_return: f64,
    pub length: u64,
    pub env_idx: u32,
    pub evaluation: u32,
}

impl EpisodeReportMessage {
    /// The wire form of `report`, checked as the learner will check it.
    pub fn from_report(report: &EpisodeReport, run_tag: u64) -> Result<Self, ProtocolError> {
        let message = Self {
            protocol_version: PROTOCOL_VERSION,
            actor_id: report.actor_id.0,
            run_tag,
            episode_id: report.episode_id.0,
            policy_version: report.policy_version.0,
            episode_return: report.episode_return,
            length: report.length,
            env_idx: report.env_idx,
            evaluation: report.evaluation as u32,
        };
        message
            .to_report(run_tag)
            .map_err(|r| ProtocolError::InvalidOutgoing {
                message: "episode report",
                field: r.reason.name(),
                expected: "a report the learner accepts".into(),
                found: r.detail,
            })?;
        Ok(message)
    }

    /// Validates and converts to [`EpisodeReport`].
    pub fn to_report(&self, run_tag: u64) -> Result<EpisodeReport, Rejection> {
        check_common(self.protocol_version, self.run_tag, run_tag)?;
        if !self.episode_return.is_finite() {
            return Err(Rejection::new(
                RejectReason::NonFinite,
                format!(
                    "expected a finite episode_return, found {}",
                    self.episode_return
                ),
            ));
        }
        if self.length == 0 {
            return Err(Rejection::new(
                RejectReason::Value,
                "expected an episode length ≥ 1, found 0",
            ));
        }
        let evaluation = wire_bool("evaluation", self.evaluation)?;
        Ok(EpisodeReport {
            actor_id: ActorId(self.actor_id),
            env_idx: self.env_idx,
            episode_id: EpisodeId(self.episode_id),
            policy_version: PolicyVersion(self.policy_version),
            episode_return: self.episode_return,
            length: self.length,
            evaluation,
        })
    }
}

fn check_common(protocol_version: u32, found_tag: u64, run_tag: u64) -> Result<(), Rejection> {
    if protocol_version != PROTOCOL_VERSION {
        return Err(Rejection::new(
            RejectReason::ProtocolVersion,
            format!("expected protocol_version {PROTOCOL_VERSION}, found {protocol_version}"),
        ));
    }
    if found_tag != run_tag {
        return Err(Rejection::new(
            RejectReason::RunId,
            format!("expected run_tag {run_tag:#x}, found {found_tag:#x}"),
        ));
    }
    Ok(())
}

fn wire_bool(field: &str, value: u32) -> Result<bool, Rejection> {
    match value {
        0 => Ok(false),
        1 => Ok(true),
        v => Err(Rejection::new(
            RejectReason::Flags,
            format!("expected {field} 0 or 1, found {v}"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_round_trip_and_rejections() {
        for phase in [Phase::Random, Phase::Policy, Phase::Evaluate] {
            let control = Control {
                seq: 7,
                phase,
                paused: true,
                shutdown: false,
            };
            let wire = ControlMessage::from_control(&control, 9);
            assert_eq!(wire.to_control(9).unwrap(), control);
        }
        let wire = ControlMessage::from_control(&Control::default(), 9);
        assert_eq!(wire.to_control(8).unwrap_err().reason, RejectReason::RunId);
        let mut bad = wire;
        bad.phase = 3;
        assert_eq!(bad.to_control(9).unwrap_err().reason, RejectReason::Value);
        let mut bad = wire;
        bad.shutdown = 2;
        assert_eq!(bad.to_control(9).unwrap_err().reason, RejectReason::Flags);
        let mut bad = wire;
        bad.protocol_version = 0;
        assert_eq!(
            bad.to_control(9).unwrap_err().reason,
            RejectReason::ProtocolVersion
        );
        assert_eq!(core::mem::size_of::<ControlMessage>(), 32);
    }

    #[test]
    fn report_round_trip_and_rejections() {
        let report = EpisodeReport {
            actor_id: ActorId(4),
            env_idx: 1,
            episode_id: EpisodeId(12),
            policy_version: PolicyVersion(33),
            episode_return: -12.25,
            length: 100,
            evaluation: true,
        };
        let wire = EpisodeReportMessage::from_report(&report, 3).unwrap();
        assert_eq!(wire.to_report(3).unwrap(), report);
        let mut bad = wire;
        bad.episode_return = f64::NAN;
        assert_eq!(
            bad.to_report(3).unwrap_err().reason,
            RejectReason::NonFinite
        );
        let mut bad = wire;
        bad.length = 0;
        assert_eq!(bad.to_report(3).unwrap_err().reason, RejectReason::Value);
        let mut outgoing = report;
        outgoing.episode_return = f64::INFINITY;
        let err = EpisodeReportMessage::from_report(&outgoing, 3)
            .unwrap_err()
            .to_string();
        assert!(err.contains("episode_return"), "{err}");
        assert_eq!(core::mem::size_of::<EpisodeReportMessage>(), 56);
    }
}
