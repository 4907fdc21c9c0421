//! The run description (issue 18): what a hand-started actor needs to join a run without
//! repeating the learner's config on its command line: the task, the layout of the weights
//! snapshots (`k`, latent size, the policy's head and hidden layers, the decoder's input and
//! hidden layers) and the acting settings
//! (exploration noise, stage 1's random chunks).
//!
//! The learner publishes it once, as JSON bytes, on `acr/<run_id>/describe` (publish-subscribe,
//! `[u8]`, history 1, so an actor that joins at any time gets it); [`read_run_description`]
//! is the actor's side. The actor's layout flags, when given, are checked against it.

use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

use crate::PROTOCOL_VERSION;
use crate::error::ProtocolError;
use crate::ids::RunId;
use crate::names::{self, ServiceNames, Side};
use crate::snapshot::{DecoderLayout, NoiseUnit, PolicyLayout, SnapshotLayout};

type Svc = ipc::Service;

/// The description's bytes are at most this long.
pub const MAX_DESCRIPTION_BYTES: usize = 16 * 1024;

/// What the learner of a run tells its actors before they act.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunDescription {
    pub protocol_version: u32,
    /// The task (one of `tasks::TASK_NAMES`).
    pub env: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub k: usize,
    pub latent_dim: usize,
    /// The latent policy: its head and hidden layers ([`PolicyLayout`]).
    pub policy: PolicyLayout,
    /// The decoder: identity, or an MLP with its input and hidden layers ([`DecoderLayout`]).
    pub decoder: DecoderLayout,
    /// The snapshots' layout id ([`SnapshotLayout::layout_id`]).
    pub layout_id: u64,
    pub expl_noise: f32,
    pub expl_noise_unit: NoiseUnit,
    pub random_scale_min: f32,
    /// The run's seed (a hand-started actor's default `--seed`).
    pub seed: u64,
    /// How long an actor waits for a vanished learner before letting go of the run's services
    /// (the learner's `actors.connect_timeout_s`; a resumed learner waits that long, and 10 s
    /// more, for them).
    pub connect_timeout_s: f64,
    /// The time limit the learner was configured with (the task table's, or `gym.max_episode_steps`
    /// for an external environment, which a Python actor passes to `gymnasium.make`); 0 when not
    /// told (a description from before this field).
    #[serde(default)]
    pub max_episode_steps: u32,
}

impl RunDescription {
    /// A run on `env` with snapshots of `layout`, and the actor's default acting settings
    /// (σ_expl 0.1 relative to `b`, uniform random chunks), seed 0 and a 30 s connect timeout:
    /// the learner sets its config's values over these.
    pub fn new(env: &str, layout: &SnapshotLayout) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            env: env.to_string(),
            obs_dim: layout.obs_dim,
            act_dim: layout.act_dim,
            k: layout.k,
            latent_dim: layout.latent_dim,
            policy: layout.policy.clone(),
            decoder: layout.decoder.clone(),
            layout_id: layout.layout_id(),
            expl_noise: 0.1,
            expl_noise_unit: NoiseUnit::B,
            random_scale_min: 1.0,
            seed: 0,
            connect_timeout_s: 30.0,
            max_episode_steps: 0,
        }
    }

    /// The snapshot layout it describes.
    pub fn layout(&self) -> SnapshotLayout {
        SnapshotLayout {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            k: self.k,
            latent_dim: self.latent_dim,
            policy: self.policy.clone(),
            decoder: self.decoder.clone(),
        }
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("a run description serialises")
    }

    /// Parses and checks the bytes (protocol version, layout id against the layout).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        let d: Self = serde_json::from_slice(bytes).map_err(|e| format!("unreadable run description: {e}"))?;
        if d.protocol_version != PROTOCOL_VERSION {
            return Err(format!(
                "the learner speaks protocol version {}, this actor {PROTOCOL_VERSION}: build both from one checkout",
                d.protocol_version
            ));
        }
        let layout = d.layout();
        layout.validate().map_err(|e| format!("run description: {e}"))?;
        if layout.layout_id() != d.layout_id {
            return Err(format!(
                "run description: layout id {:#018x} does not match its layout ({:#018x})",
                d.layout_id,
                layout.layout_id()
            ));
        }
        Ok(d)
    }
}

/// The learner's side: the service and its one publisher, kept alive with the endpoint.
pub(crate) struct DescriptionPublisher {
    publisher: iceoryx2::port::publisher::Publisher<Svc, [u8], ()>,
    _service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], ()>,
    name: String,
}

impl DescriptionPublisher {
    /// Creates `acr/<run>/describe` on `node` and publishes `bytes` once (history 1).
    pub(crate) fn create(
        node: &Node<Svc>,
        names: &ServiceNames,
        max_actors: usize,
        bytes: &[u8],
    ) -> Result<Self, ProtocolError> {
        let name = names.describe.clone();
        if bytes.is_empty() || bytes.len() > MAX_DESCRIPTION_BYTES {
            return Err(ProtocolError::InvalidConfig {
                field: "description",
                expected: format!("1..={MAX_DESCRIPTION_BYTES} bytes"),
                found: bytes.len().to_string(),
            });
        }
        let service = node
            .service_builder(&names::service_name(&name)?)
            .publish_subscribe::<[u8]>()
            .enable_safe_overflow(true)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .max_publishers(1)
            // The actors' own reader nodes, one each at most at a time, beside their nodes.
            .max_subscribers(max_actors)
            .max_nodes(2 * max_actors + 1)
            .create()
            .map_err(|e| ProtocolError::ipc(&name, "service create", e))?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(bytes.len())
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ProtocolError::ipc(&name, "publisher create", e))?;
        let sample = publisher.loan_slice_uninit(bytes.len()).map_err(|e| ProtocolError::ipc(&name, "loan", e))?;
        let sample = sample.write_from_slice(bytes);
        sample.send().map_err(|e| ProtocolError::ipc(&name, "send", e))?;
        Ok(Self { publisher, _service: service, name })
    }

    /// Hands the description to subscribers that connected since the last call.
    pub(crate) fn update_connections(&self) -> Result<(), ProtocolError> {
        self.publisher.update_connections().map_err(|e| ProtocolError::ipc(&self.name, "update connections", e))
    }
}

/// The actor's side: waits up to `timeout` for run `run_id`'s learner and reads its
/// description, from a node of its own that is gone when this returns.
pub fn read_run_description(run_id: &RunId, timeout: Duration) -> Result<RunDescription, String> {
    // The whole wait, from here: for the service, then for its first sample.
    let mut waiting = crate::wake::LearnerWait::new(run_id, timeout);
    let iox_config = names::iceoryx_config(run_id, Side::Actor).map_err(|e| e.to_string())?;
    let names = ServiceNames::new(run_id);
    // Declared before the node so that it is dropped after it (see `RunDomainGuard`).
    let _domain = crate::wake::RunDomainGuard { config: iox_config.clone() };
    let node = NodeBuilder::new()
        .name(&names::node_name(&format!("describe-{}", std::process::id())).map_err(|e| e.to_string())?)
        .config(&iox_config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| format!("cannot create an iceoryx2 node: {e:?}"))?;
    let service_name = names::service_name(&names.describe).map_err(|e| e.to_string())?;
    let service = loop {
        match node.service_builder(&service_name).publish_subscribe::<[u8]>().open() {
            Ok(s) => break s,
            Err(_) if !waiting.over() => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => {
                return Err(format!(
                    "no learner of run `{run_id}` answered within {:.0} s ({e:?}): start it first (its run.name is the run id), or pass --run-id",
                    timeout.as_secs_f64()
                ));
            }
        }
    };
    let subscriber = service
        .subscriber_builder()
        .create()
        .map_err(|e| format!("cannot subscribe to {}: {e:?}", names.describe))?;
    loop {
        match subscriber.receive() {
            Ok(Some(sample)) => return RunDescription::from_bytes(sample.payload()),
            Ok(None) if !waiting.over() => std::thread::sleep(Duration::from_millis(20)),
            Ok(None) => {
                return Err(format!(
                    "the learner of run `{run_id}` published no run description within {:.0} s",
                    timeout.as_secs_f64()
                ));
            }
            Err(e) => return Err(format!("cannot read the run description: {e:?}")),
        }
    }
}
