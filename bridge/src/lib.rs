//! `bridge`: a run's actors on other hosts, over Zenoh.
//!
//! iceoryx2 is shared memory, one host. A bridge runs on each host beside the local iceoryx2
//! services and carries the run's messages over Zenoh (TCP in clear, or mutual TLS over TCP
//! or QUIC; optionally user/password authentication):
//!
//! ```text
//!  host A (learner)                                   host B (actors)
//!  learner ⇄ iceoryx2 ⇄ bridge learner-host ⇄ Zenoh ⇄ bridge actor-host ⇄ iceoryx2 ⇄ actor -n 2
//! ```
//!
//! - [`learner_host`]: reads the learner's weights and control and sends them down; turns
//!   each remote actor into a local proxy `actor-<id>` that forwards its chunks and reports.
//! - [`actor_host`]: is the learner to the actors of its host (it creates the run's services
//!   from the learner's run description), sends their chunks and reports up, within a window
//!   of unacknowledged frames.
//! - [`wire`]: the frames that cross hosts (explicit little-endian layout, validated on
//!   receipt, sequence numbers and acknowledgements).
//! - [`net`]: the Zenoh session's configuration and the run's key expressions.
//!
//! A crate of its own so that Zenoh (about 240 crates with TLS, 18 more with QUIC) is built only
//! for the bridge: the learner and the actors do not link it.

pub mod actor_host;
pub mod certs;
pub mod learner_host;
pub mod net;
pub mod wire;

/// Writes `stats` as JSON to `path` (through a temporary file and a rename, so a reader never
/// sees half of it). Failures are logged, not fatal: the counters are for watching.
pub fn write_stats<T: serde::Serialize>(path: Option<&std::path::Path>, stats: &T) {
    let Some(path) = path else { return };
    let tmp = path.with_extension("tmp");
    let result = serde_json::to_vec(stats)
        .map_err(std::io::Error::other)
        .and_then(|bytes| std::fs::write(&tmp, bytes))
        .and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = result {
        tracing::warn!(path = %path.display(), error = %e, "cannot write the bridge's counters");
    }
}
