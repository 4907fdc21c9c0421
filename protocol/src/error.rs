//! The errors of this crate. A message that fails validation on receive is not an error: it is
//! a [`crate::validate::Rejection`], counted and logged, and the endpoint goes on.

use std::time::Duration;

/// Everything that can go wrong when building, opening or using the services.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// A run id with characters or a length that cannot be part of a service name.
    #[error("invalid run id {found:?}: expected 1 to {max_len} characters from a-z, 0-9, '-', '_'")]
    InvalidRunId { found: String, max_len: usize },

    /// A configuration value out of its range (dims, buffer sizes, timeouts).
    #[error("invalid {field}: expected {expected}, found {found}")]
    InvalidConfig {
        field: &'static str,
        expected: String,
        found: String,
    },

    /// An outgoing message that the receiver would reject (checked before sending so that the
    /// sender learns of its own bug).
    #[error("invalid outgoing {message} field {field}: expected {expected}, found {found}")]
    InvalidOutgoing {
        message: &'static str,
        field: &'static str,
        expected: String,
        found: String,
    },

    /// An iceoryx2 call failed.
    #[error("iceoryx2 {op} failed on {service}: {detail}")]
    Ipc {
        service: String,
        op: &'static str,
        detail: String,
    },

    /// The actor could not open the run's services: no learner has created them.
    #[error(
        "service {service} does not exist after waiting {waited:?}: is the learner of run {run_id} running?"
    )]
    ServiceMissing {
        service: String,
        run_id: String,
        waited: Duration,
    },

    /// The learner's node is dead or gone and did not come back within the grace period.
    #[error(
        "the learner of run {run_id} is gone (node {node} dead or missing for {waited:?}, grace {grace:?})"
    )]
    LearnerGone {
        run_id: String,
        node: String,
        waited: Duration,
        grace: Duration,
    },

    /// Another live actor of the run has this actor id.
    #[error(
        "actor id {actor_id} is taken in run {run_id} (an actor with it is running): give this one another --actor-id, or leave the option out to take a free one"
    )]
    ActorIdTaken { actor_id: u32, run_id: String },

    /// A weights snapshot longer than the publisher was created for.
    #[error(
        "weights snapshot of {len} floats exceeds max_weights_len {max} set when the service acr/{run_id}/weights was created"
    )]
    WeightsTooLong {
        len: usize,
        max: usize,
        run_id: String,
    },
}

impl ProtocolError {
    /// Whether the error is the input's (a run id, a value, an actor id given that cannot be
    /// used): exit status 2 in the binaries ([`crate::exit`]).
    pub fn is_bad_input(&self) -> bool {
        matches!(self, ProtocolError::InvalidRunId { .. } | ProtocolError::InvalidConfig { .. } | ProtocolError::ActorIdTaken { .. })
    }

    pub(crate) fn ipc(
        service: impl Into<String>,
        op: &'static str,
        err: impl core::fmt::Debug,
    ) -> Self {
        ProtocolError::Ipc {
            service: service.into(),
            op,
            detail: format!("{err:?}"),
        }
    }
}
