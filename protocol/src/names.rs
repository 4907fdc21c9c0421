//! Every service name, node name and iceoryx2 configuration of a run, built from its
//! [`RunId`] in this one place.
//!
//! Two layers keep runs apart: every service is named `acr/<run_id>/<what>`, and every file
//! iceoryx2 creates starts with the prefix `acr<uid>_<run_id>_`, so `Node::list` of one run
//! never sees another run's nodes either.
//!
//! Users are kept apart too: the prefix carries the effective user id, so two users' runs of
//! the same name never meet in /dev/shm, and iceoryx2's service, node and socket files live in
//! a folder of the user's own, [`ipc_root`] (`/tmp/acr-iceoryx2-<uid>/`, mode 0700; iceoryx2's
//! shared `/tmp/iceoryx2/` is made 0750 by whoever comes first, which shuts every other user
//! out). iceoryx2 makes its shared memory 0600: another user can neither read nor write it.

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

/// The effective user id of this process.
pub fn uid() -> u32 {
    unsafe extern "C" {
        fn geteuid() -> u32;
    }
    // SAFETY: geteuid(2) takes nothing and cannot fail.
    unsafe { geteuid() }
}

/// The folder of this user's iceoryx2 files (services, nodes, sockets): `/tmp/acr-iceoryx2-<uid>/`.
pub fn ipc_root() -> String {
    ipc_root_of(uid())
}

/// [`ipc_root`] of user `uid`.
pub fn ipc_root_of(uid: u32) -> String {
    format!("/tmp/acr-iceoryx2-{uid}/")
}

/// The folders a run's iceoryx2 files are in: /dev/shm (shared memory) and [`ipc_root`] (with
/// its `services/` and `nodes/` folders below it).
pub fn ipc_dirs() -> [String; 2] {
    ["/dev/shm".to_string(), ipc_root()]
}

/// Makes [`ipc_root`] if it is missing (mode 0700) and checks that it is this user's alone: a
/// folder another user made first (to read or inject into this user's services) is refused
/// with what to do.
fn ensure_ipc_root() -> Result<(), ProtocolError> {
    check_private_dir(std::path::Path::new(&ipc_root()), uid())
}

fn check_private_dir(dir: &std::path::Path, uid: u32) -> Result<(), ProtocolError> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    let refuse = |found: String| ProtocolError::InvalidConfig {
        field: "iceoryx2 root folder",
        expected: format!("{} a folder of user {uid} with mode 0700 (remove it; it is made again)", dir.display()),
        found,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(refuse(format!("cannot create it: {e}"))),
    }
    let meta = std::fs::symlink_metadata(dir).map_err(|e| refuse(format!("cannot read it: {e}")))?;
    if !meta.is_dir() {
        return Err(refuse("not a folder".into()));
    }
    if meta.uid() != uid {
        return Err(refuse(format!("owned by user {}", meta.uid())));
    }
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(refuse(format!("mode {mode:04o}")));
    }
    Ok(())
}

/// The prefix of every file iceoryx2 creates for `run_id` (in /dev/shm and under
/// [`ipc_root`]) in this process's host namespace ([`NAMESPACE_ENV`]): tests check that none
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
    file_prefix_of(uid(), run_id, ns)
}

/// The file prefix of user `uid`'s run `run_id` in namespace `ns`: `acr<uid>_<run_id>_` (or
/// `acr<uid>_<run_id>.<ns>_`). The `_` after the uid keeps one user's prefixes from starting
/// with another's.
pub fn file_prefix_of(uid: u32, run_id: &RunId, ns: Option<&str>) -> String {
    match ns {
        None => format!("acr{uid}_{}_", run_id.as_str()),
        Some(ns) => format!("acr{uid}_{}.{ns}_", run_id.as_str()),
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
    /// `describe`).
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

/// The iceoryx2 configuration of one run and side: this user's root folder ([`ipc_root`],
/// made and checked here), the run's file prefix, and dead-node cleanup left to the learner
/// (actors do not clean up each other on creation, so that the learner is the one that sees an
/// actor's node dead and reports it).
pub(crate) fn iceoryx_config(run_id: &RunId, side: Side) -> Result<Config, ProtocolError> {
    let mut config = base_config()?;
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

/// iceoryx2's defaults with this user's root folder ([`ipc_root`], made and checked): what
/// every iceoryx2 configuration of this project starts from.
pub fn base_config() -> Result<Config, ProtocolError> {
    ensure_ipc_root()?;
    let mut config = Config::default();
    let root = ipc_root();
    let path = iceoryx2::prelude::Path::new(root.as_bytes()).map_err(|e| ProtocolError::InvalidConfig {
        field: "iceoryx2 root folder",
        expected: "a path iceoryx2 accepts".into(),
        found: format!("{root:?} ({e:?})"),
    })?;
    config.global.set_root_path(&path);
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
        let me = uid();
        assert_eq!(file_prefix(&run), format!("acr{me}_r1_"));
        assert_eq!(file_prefix_of(0, &run, None), "acr0_r1_");
        assert!(!file_prefix_of(1, &run, None).starts_with(&file_prefix_of(10, &run, None)));
        assert!(!file_prefix_of(10, &run, None).starts_with(&file_prefix_of(1, &run, None)));
        let other = ServiceNames::new(&RunId::new("r2").unwrap());
        assert_ne!(names.weights, other.weights);
        assert!(iceoryx_config(&run, Side::Learner).is_ok());
        assert_eq!(file_prefix_in(&run, Some("host-b")), format!("acr{me}_r1.host-b_"));
        assert!(!file_prefix_in(&run, Some("b")).starts_with(&file_prefix_in(&run, None)));
        let dotted = FileName::new(file_prefix_in(&run, Some("b")).as_bytes());
        assert!(dotted.is_ok(), "{dotted:?}");
    }

    #[test]
    fn the_root_folder_must_be_this_users_alone() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("acr-root-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // Made with mode 0700 when missing, and accepted as it is after that.
        check_private_dir(&dir, uid()).unwrap();
        let mode = std::fs::metadata(&dir).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        check_private_dir(&dir, uid()).unwrap();
        // Another user's folder, or one others can enter, is refused by what is wrong.
        let err = check_private_dir(&dir, uid() + 1).unwrap_err().to_string();
        assert!(err.contains("owned by user") && err.contains("remove it"), "{err}");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
        let err = check_private_dir(&dir, uid()).unwrap_err().to_string();
        assert!(err.contains("mode 0755"), "{err}");
        std::fs::remove_dir(&dir).unwrap();
        std::fs::write(&dir, b"").unwrap();
        assert!(check_private_dir(&dir, uid()).unwrap_err().to_string().contains("not a folder"));
        std::fs::remove_file(&dir).unwrap();
        assert_eq!(ipc_root_of(1000), "/tmp/acr-iceoryx2-1000/");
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
