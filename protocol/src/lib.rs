//! The contract between the ACR learner and its actors.
//!
//! Every type that crosses a process boundary, every service name and the endpoints that open
//! them live here. Architecture invariant: this crate knows nothing of burn or MuJoCo.
//! Transport: iceoryx2 0.10 `ipc` services, zero-copy through shared memory.
//!
//! # Layout
//! - [`ids`]: newtypes for the run, actors, episodes and versions ([`RunId`], [`ActorId`],
//!   [`PolicyVersion`], [`WeightsVersion`], …).
//! - [`names`]: every service name (`acr/<run_id>/<what>`), node name and the per-run iceoryx2
//!   file prefix, built from the run id in one place.
//! - [`chunk`]: chunk transitions (actor → learner): [`Dims`], the fixed [`ChunkHeader`], the
//!   `[f32]` payload layout and its validation.
//! - [`weights`]: weights snapshots (learner → actors): [`WeightsHeader`] and its validation.
//! - [`messages`]: episode reports (actor → learner) and control (learner → actors).
//! - [`validate`]: rejection reasons and per-reason counters.
//! - [`learner`]: [`LearnerEndpoint`], which creates the services and owns dead-node clean-up.
//! - [`actor`]: [`ActorEndpoint`], which opens them.
//! - [`observer`]: [`observer::RunObserver`], a non-actor on the learner's host that reads its
//!   weights and control (the Zenoh bridge's learner side), and [`observer::ActorIdHold`].
//! - `downlink` (private): the weights and control subscribers and their receive rules, which
//!   the actor and the observer share.
//! - [`snapshot`]: the flat `[f32]` weights layout (policy, decoder, `μ`, `σ`) and a plain-Rust
//!   forward over it, which actors run without autodiff.
//! - [`tasks`]: the task table: [`TASK_NAMES`](tasks::TASK_NAMES) and each task's static
//!   [`EnvSpec`](tasks::EnvSpec) (sizes, action bounds, time limit), what the learner sizes its
//!   networks from without linking MuJoCo; `actors` builds the envs from the same table.
//! - [`terminal`]: whether the binaries' logs may carry colour (a terminal, no `NO_COLOR`).
//! - [`exit`]: the exit statuses every binary ends with (0, 1 a failed run, 2 bad input, 130)
//!   and [`exit::BadInput`], the mark of an error the user's input caused.
//! - [`draws`]: the standard-normal draws (Box–Muller) every random stream of the actors and
//!   the learner uses, one function per stream kind.
//! - [`describe`]: the run description a hand-started actor reads to join a run (the task, the
//!   snapshot layout, the acting settings).
//! - [`policy_file`]: the exported policy, a weights snapshot as a safetensors file
//!   (`learner export` writes it; `actor --policy` and the Python module read it).
//! - [`error`]: [`ProtocolError`], the errors of this crate.
//! - [`signals`]: SIGINT and SIGTERM as a flag, for the actor's and the bridge's loops.
//! - `wake` (private): blocking waits and node liveness, shared by both endpoints.
//!
//! Both endpoints are `!Send`: iceoryx2's `ipc` service is single-threaded, so create each
//! endpoint in the thread that uses it (and hand data to other threads by value).
//!
//! # A round trip
//! ```no_run
//! use std::time::Duration;
//! use protocol::*;
//!
//! # fn main() -> Result<(), ProtocolError> {
//! let run = RunId::new("demo")?;
//! let dims = Dims::new(23, 7, 7, 4)?;
//! let mut learner = LearnerEndpoint::create(LearnerConfig::new(run.clone(), dims))?;
//! // In the actor process:
//! let spec = WeightsSpec { layout_id: LayoutId(1), len: 1000 };
//! let mut actor = ActorEndpoint::connect(ActorConfig::new(run, ActorId(0), dims, spec))?;
//! let mut chunk = actor.loan_chunk(ChunkMeta {
//!     env_idx: 0, episode_id: EpisodeId(0), chunk_idx: 0,
//!     policy_version: PolicyVersion::RANDOM, k_executed: 4, flags: ChunkFlags::RANDOM_PHASE,
//! })?;
//! chunk.writer().rewards_mut().fill(1.0);
//! chunk.send()?;
//! // Back in the learner process:
//! learner.wait(Duration::from_secs(1))?;
//! while let Some(chunk) = learner.try_recv_chunk()? {
//!     let view = chunk.view();
//!     assert_eq!(view.executed_rewards(), &[1.0; 4]);
//! }
//! # Ok(())
//! # }
//! ```

pub mod actor;
pub mod chunk;
pub mod describe;
mod downlink;
pub mod draws;
pub mod error;
pub mod exit;
pub mod ids;
pub mod learner;
pub mod messages;
pub mod names;
pub mod observer;
pub mod policy_file;
pub mod signals;
pub mod snapshot;
pub mod tasks;
pub mod terminal;
pub mod validate;
mod wake;
pub mod weights;

pub use actor::{ActorConfig, ActorEndpoint, ActorStats, ActorWake, ChunkLoan, Weights};
pub use chunk::{ChunkFlags, ChunkHeader, ChunkMeta, ChunkMut, ChunkRef, Dims, validate_chunk};
pub use error::ProtocolError;
pub use ids::{
    ActorId, EpisodeId, LayoutId, PolicyVersion, RepresentationVersion, RunId, WeightsVersion,
};
pub use learner::{
    LearnerConfig, LearnerEndpoint, LearnerStats, LearnerWake, Membership, ReceivedChunk,
    WeightsLoan,
};
pub use messages::{Control, ControlMessage, EpisodeReport, EpisodeReportMessage, Phase};
pub use names::ServiceNames;
pub use validate::{MessageKind, RejectReason, Rejection, RejectionCounts};
pub use weights::{WeightsHeader, WeightsMeta, WeightsSpec, validate_weights};

/// The protocol version, in every header. Raise it with any change to a message layout (and
/// the `.v1` in the `type_name`s, so that iceoryx2 refuses to connect mismatched builds).
pub const PROTOCOL_VERSION: u32 = 1;
