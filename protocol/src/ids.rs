//! Identifiers and versions that cross the process boundary, as newtypes so that an actor id
//! cannot be passed where an environment index is expected.

use core::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::error::ProtocolError;

/// The longest run id accepted: it becomes part of file names in /dev/shm and of service names,
/// both of which iceoryx2 bounds.
pub const MAX_RUN_ID_LEN: usize = 40;

/// The id of one training run. Every service name and the iceoryx2 file prefix are built from
/// it (see `names`), so two runs on one host, and tests running in parallel, never see
/// each other's services.
///
/// Allowed: 1 to [`MAX_RUN_ID_LEN`] characters from `a-z`, `0-9`, `-` and `_`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct RunId(String);

impl RunId {
    /// Validates `value` as a run id.
    pub fn new(value: impl Into<String>) -> Result<Self, ProtocolError> {
        let value = value.into();
        let valid_chars = value
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
        if value.is_empty() || value.len() > MAX_RUN_ID_LEN || !valid_chars {
            return Err(ProtocolError::InvalidRunId {
                found: value,
                max_len: MAX_RUN_ID_LEN,
            });
        }
        Ok(Self(value))
    }

    /// A run id that is unique on this host: `tag` (sanitised, cut to 16 characters), the
    /// process id, the wall-clock microseconds and a per-process counter. Used by tests and
    /// benchmarks so that parallel runs never share services.
    pub fn unique(tag: &str) -> Self {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let tag: String = tag
            .chars()
            .map(|c| c.to_ascii_lowercase())
            .filter(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || *c == '-')
            .take(16)
            .collect();
        let micros = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let tag = if tag.is_empty() {
            "run".to_string()
        } else {
            tag
        };
        // 16 + 1 + up to 7 (pid, base 36) + 1 + 4 (micros, base 36, last 4 digits) + 1 + n.
        let value = format!(
            "{tag}-{}-{}-{}",
            base36(std::process::id() as u64),
            base36(micros % 1_679_616), // 36^4: a few seconds of resolution is enough with pid and n
            base36(n)
        );
        Self::new(value).expect("a sanitised tag with pid, time and counter is a valid run id")
    }

    /// The id as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// A 64-bit tag of the run id (FNV-1a), carried in every message header so that a message
    /// from another run is rejected even if it reached this run's services by mistake.
    pub fn tag(&self) -> u64 {
        fnv1a64(self.0.as_bytes())
    }
}

/// FNV-1a 64 of `bytes`: the run tag, the snapshot layout id and the Zenoh bridge's host id.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for &byte in bytes {
        hash ^= u64::from(byte);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

fn base36(mut value: u64) -> String {
    const DIGITS: &[u8; 36] = b"0123456789abcdefghijklmnopqrstuvwxyz";
    if value == 0 {
        return "0".to_string();
    }
    let mut out = Vec::new();
    while value > 0 {
        out.push(DIGITS[(value % 36) as usize]);
        value /= 36;
    }
    out.reverse();
    String::from_utf8(out).expect("base-36 digits are ascii")
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for RunId {
    type Error = ProtocolError;
    fn try_from(value: String) -> Result<Self, Self::Error> {
        Self::new(value)
    }
}

impl From<RunId> for String {
    fn from(value: RunId) -> Self {
        value.0
    }
}

macro_rules! id_newtype {
    ($(#[$doc:meta])* $name:ident($inner:ty)) => {
        $(#[$doc])*
        #[derive(
            Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize,
        )]
        #[serde(transparent)]
        pub struct $name(pub $inner);

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{}", self.0)
            }
        }
    };
}

id_newtype!(
    /// One actor process of a run (its iceoryx2 node is named `actor-<id>`).
    ActorId(u32)
);
id_newtype!(
    /// An episode, counted per actor (and per environment inside it, as the actor chooses).
    EpisodeId(u64)
);
id_newtype!(
    /// The version of one weights snapshot. The learner raises it with every publish, starting
    /// at 1; an actor only accepts a snapshot newer than the one it holds.
    WeightsVersion(u64)
);
id_newtype!(
    /// The version of the action-chunk representation (decoder, `μ`, `σ`, `b`). The learner
    /// raises it after each periodic representation update (appendix A.1).
    RepresentationVersion(u64)
);
id_newtype!(
    /// The weights version an actor acted with, recorded in every chunk and episode report.
    /// [`PolicyVersion::RANDOM`] (0) means no policy: the uniform random phase, or no snapshot
    /// received yet. Policy lag = learner's current weights version − this.
    PolicyVersion(u64)
);
id_newtype!(
    /// The id of a flat weights layout, defined by `snapshot`; the actor rejects a
    /// snapshot whose layout it does not expect.
    LayoutId(u64)
);

impl PolicyVersion {
    /// No policy was used: random phase, or no snapshot yet.
    pub const RANDOM: PolicyVersion = PolicyVersion(0);
}

impl From<WeightsVersion> for PolicyVersion {
    fn from(value: WeightsVersion) -> Self {
        PolicyVersion(value.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_id_rejects_bad_characters_and_lengths() {
        assert!(RunId::new("ok-run_1").is_ok());
        assert!(RunId::new("").is_err());
        assert!(RunId::new("Upper").is_err());
        assert!(RunId::new("a/b").is_err());
        assert!(RunId::new("x".repeat(MAX_RUN_ID_LEN + 1)).is_err());
        let err = RunId::new("a b").unwrap_err().to_string();
        assert!(err.contains("run id"), "{err}");
    }

    #[test]
    fn unique_run_ids_differ_and_are_valid() {
        let a = RunId::unique("Test Name!");
        let b = RunId::unique("Test Name!");
        assert_ne!(a, b);
        assert!(a.as_str().starts_with("testname-"), "{a}");
        assert_ne!(a.tag(), b.tag());
    }
}
