//! Every service name, node name and iceoryx2 configuration of a run, built from its
//! [`RunId`] in this one place.
//!
//! Two layers keep runs apart: every service is named `acr/<run_id>/<what>`, and every file
//! iceoryx2 creates (in /dev/shm and /tmp/iceoryx2) starts with the prefix `acr_<run_id>_`, so
//! `Node::list` of one run never sees another run's nodes either.

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

use crate::error::ProtocolError;
use crate::ids::{ActorId, RunId};

/// The name of the learner's iceoryx2 node; actors look for it to know the learner is alive.
pub const LEARNER_NODE_NAME: &str = "learner";

/// The name of an actor's iceoryx2 node; the learner reads the actor id back from it when the
/// node dies.
pub fn actor_node_name(actor_id: ActorId) -> String {
    format!("actor-{}", actor_id.0)
}

/// The actor id in a node name made by [`actor_node_name`].
pub fn parse_actor_node_name(name: &str) -> Option<ActorId> {
    name.strip_prefix("actor-")?.parse().ok().map(ActorId)
}

/// The environment variable that names this process's **host namespace**: two processes of
/// one run see each other over iceoryx2 only when they have the same one. Unset (the normal
/// case), a run's files start with `acr_<run_id>_`; set to `NS` (1–16 characters of
/// `a-z 0-9 -`), with `acr_<run_id>.NS_`, a separate set of services and nodes on the same
/// machine. It lets one machine play two hosts joined by the Zenoh bridge (`bridge/`: its tests
/// and benchmark); on real hosts it stays unset.
pub const NAMESPACE_ENV: &str = "ACR_IOX_NAMESPACE";

/// This process's host namespace ([`NAMESPACE_ENV`]), `None` when unset or empty.
pub fn namespace() -> Result<Option<String>, ProtocolError> {
    let Ok(ns) = std::env::var(NAMESPACE_ENV) else { return Ok(None) };
    if ns.is_empty() {
        return Ok(None);
    }
    let valid = ns.len() <= 16 && ns.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
    if !valid {
        return Err(ProtocolError::InvalidConfig {
            field: NAMESPACE_ENV,
            expected: "1-16 characters of a-z, 0-9 and -".into(),
            found: format!("{ns:?}"),
        });
    }
    Ok(Some(ns))
}

/// The prefix of every file iceoryx2 creates for `run_id` (in /dev/shm and under
/// /tmp/iceoryx2) in this process's host namespace ([`NAMESPACE_ENV`]): tests check that none
/// is left behind. An invalid namespace is left out here; [`iceoryx_config`] refuses it.
pub fn file_prefix(run_id: &RunId) -> String {
    match namespace() {
        Ok(Some(ns)) => file_prefix_in(run_id, Some(&ns)),
        _ => file_prefix_in(run_id, None),
    }
}

/// The file prefix of `run_id` in host namespace `ns` (`None`: the default one). The `.` cannot
/// occur in a run id, so no namespace's prefix starts with another run's.
pub fn file_prefix_in(run_id: &RunId, ns: Option<&str>) -> String {
    match ns {
        None => format!("acr_{}_", run_id.as_str()),
        Some(ns) => format!("acr_{}.{ns}_", run_id.as_str()),
    }
}

/// The service names of one run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// Chunk transitions, actor → learner (publish-subscribe, `[f32]` + [`crate::ChunkHeader`]).
    pub chunks: String,
    /// Weights snapshots, learner → actors (publish-subscribe, `[f32]` + [`crate::WeightsHeader`]).
    pub weights: String,
    /// Episode reports, actor → learner (publish-subscribe, [`crate::EpisodeReportMessage`]).
    pub reports: String,
    /// Control, learner → actors (publish-subscribe, [`crate::ControlMessage`]).
    pub control: String,
    /// The run description, learner → actors (publish-subscribe, `[u8]` JSON, history 1;
    /// [`crate::describe`]).
    pub describe: String,
    /// Wake-ups for the learner: a chunk or report arrived, a notifier died (event).
    pub to_learner: String,
    /// Wake-ups for the actors: weights or control arrived, a notifier died (event).
    pub to_actors: String,
}

impl ServiceNames {
    pub fn new(run_id: &RunId) -> Self {
        let name = |what: &str| format!("acr/{}/{what}", run_id.as_str());
        Self {
            chunks: name("chunks"),
            weights: name("weights"),
            reports: name("reports"),
            control: name("control"),
            describe: name("describe"),
            to_learner: name("to_learner"),
            to_actors: name("to_actors"),
        }
    }
}

/// Which side a configuration is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Side {
    Learner,
    Actor,
}

/// The iceoryx2 configuration of one run and side: the run's file prefix, and dead-node
/// cleanup left to the learner (actors do not clean up each other on creation, so that the
/// learner is the one that sees an actor's node dead and reports it).
pub(crate) fn iceoryx_config(run_id: &RunId, side: Side) -> Result<Config, ProtocolError> {
    let mut config = Config::default();
    let prefix = file_prefix_in(run_id, namespace()?.as_deref());
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| ProtocolError::InvalidConfig {
            field: "run_id",
            expected: "a run id usable as an iceoryx2 file prefix".into(),
            found: format!("{prefix:?} ({e:?})"),
        })?;
    let learner = side == Side::Learner;
    config.global.node.cleanup_dead_nodes_on_creation = learner;
    config.global.service.cleanup_dead_nodes_on_open = learner;
    Ok(config)
}

pub(crate) fn service_name(name: &str) -> Result<ServiceName, ProtocolError> {
    ServiceName::new(name).map_err(|e| ProtocolError::ipc(name, "service name", e))
}

pub(crate) fn node_name(name: &str) -> Result<NodeName, ProtocolError> {
    NodeName::new(name).map_err(|e| ProtocolError::ipc(name, "node name", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_carry_the_run_id() {
        let run = RunId::new("r1").unwrap();
        let names = ServiceNames::new(&run);
        assert_eq!(names.chunks, "acr/r1/chunks");
        assert_eq!(names.to_actors, "acr/r1/to_actors");
        assert_eq!(file_prefix(&run), "acr_r1_");
        let other = ServiceNames::new(&RunId::new("r2").unwrap());
        assert_ne!(names.weights, other.weights);
        assert!(iceoryx_config(&run, Side::Learner).is_ok());
        assert_eq!(file_prefix_in(&run, Some("host-b")), "acr_r1.host-b_");
        assert!(!file_prefix_in(&run, Some("b")).starts_with(&file_prefix_in(&run, None)));
        let dotted = FileName::new(file_prefix_in(&run, Some("b")).as_bytes());
        assert!(dotted.is_ok(), "{dotted:?}");
    }

    #[test]
    fn actor_node_names_round_trip() {
        assert_eq!(
            parse_actor_node_name(&actor_node_name(ActorId(17))),
            Some(ActorId(17))
        );
        assert_eq!(parse_actor_node_name("learner"), None);
        assert_eq!(parse_actor_node_name("actor-x"), None);
    }
}
