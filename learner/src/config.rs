//! The learner configuration: a TOML file read with serde `deny_unknown_fields`, every field
//! documented and range-checked.
//!
//! Hyperparameter structs live beside the algorithm they configure (`repr`, `td3`, …); each
//! derives `Deserialize` with `#[serde(default, deny_unknown_fields)]`, has the paper's values
//! as its `Default`, and checks its ranges with [`check_range`] in a `validate` method.
//! [`check_range`] and [`RangeError`] live in the leaf module [`checks`](crate::checks)
//! (re-exported here), so `repr` and `td3` do not import this module while it imports their
//! sections. A field that moved to another section is refused by its old name with an error
//! that names the new place ([`MOVED`]).

pub use crate::checks::{RangeError, check_range};
/// `[replay]` (defined beside the replay buffers, [`crate::replay::ReplayConfig`]).
pub use crate::replay::ReplayConfig;

/// The fields that moved to another section, `(old dotted key, new dotted key, when)`: a
/// config that still sets an old one (in its file or by `--set`) is refused with an error
/// naming the new place ([`moved_message`]), and [`rename_moved`] reads committed results
/// written before.
pub const MOVED: &[(&str, &str, &str)] = &[
    // The knobs every algorithm shares left `[td3]`.
    ("td3.hidden", "policy.hidden", "issue 34"),
    ("td3.batch_size", "replay.batch_size", "issue 34"),
    ("td3.buffer_size", "replay.buffer_size", "issue 34"),
];

/// Why a config that sets the field `old`, which moved to `new` (at `when`), is refused.
pub fn moved_message(old: &str, new: &str, when: &str) -> String {
    let (section, field) = new.split_once('.').unwrap_or(("", new));
    format!(
        "`{old}` moved to `{new}` ({when}): set `{field}` under `[{section}]` (or `--set {new}=…`); \
         a config an earlier build wrote with it (a run folder's config.toml, a checkpoint's) is refused \
         too, so its run cannot be resumed by this build"
    )
}

/// Renames the [`MOVED`] fields of `table` (a config read from committed results, such as a
/// grid cell folder's `config.toml` written before the move) to their new places, as
/// `grid::cell::read_metrics` renames old metric names; a new key already set wins. Returns
/// how many it moved.
pub fn rename_moved(table: &mut toml::Table) -> usize {
    let mut moved = 0;
    for (old, new, _) in MOVED {
        let (old_section, old_field) = old.split_once('.').expect("a dotted key");
        let (new_section, new_field) = new.split_once('.').expect("a dotted key");
        let Some(value) = table.get_mut(old_section).and_then(|t| t.as_table_mut()).and_then(|t| t.remove(old_field)) else {
            continue;
        };
        let section = table
            .entry(new_section.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let Some(section) = section.as_table_mut() {
            section.entry(new_field.to_string()).or_insert(value);
            moved += 1;
        }
    }
    moved
}

/// The fields (dotted keys) a resumed run may change: `[actors]`, `[checkpoint]`,
/// `run.total_env_steps` and `schedule.metrics_interval_s`; and the inputs of the budget's
/// derivation (`schedule.from_budget`, `schedule.max_random_steps`), which change nothing in a
/// resolved config (it has every derived value written out) and which a config written before
/// they existed lacks.
pub fn resume_may_change(key: &str) -> bool {
    key.starts_with("actors.")
        || key == "gym.python"
        || key.starts_with("checkpoint.")
        || key == "run.total_env_steps"
        || key == "schedule.metrics_interval_s"
        || key == "schedule.from_budget"
        || key == "schedule.max_random_steps"
}

/// The fields only the ACR representation reads (`repr/acr/`, which `run.representation =
/// "acr"` alone builds; its ablations are switches of it): two configs of any other
/// representation describe the same run whatever these hold, so neither `--resume` nor a grid's
/// done cell is refused over them (an ACR default that moved since a TD3 run started, say).
pub const READ_ONLY_BY_ACR: [&str; 4] =
    ["acr.lambda", "acr.range_quantile", "acr.decoder_box_fraction", "acr.decoder_reconstruction"];

/// Whether neither of the configs `a` and `b` (TOML tables) reads the dotted field `key`: one of
/// [`READ_ONLY_BY_ACR`] where both runs' `run.representation` is another (a table without one
/// is ACR's, the default).
pub fn unread_by_both(a: &toml::Value, b: &toml::Value, key: &str) -> bool {
    let acr = |v: &toml::Value| {
        v.get("run").and_then(|r| r.get("representation")).and_then(|r| r.as_str()).is_none_or(|r| r == "acr")
    };
    READ_ONLY_BY_ACR.contains(&key) && !acr(a) && !acr(b)
}

/// The first dotted key (in key order) whose value differs between the configs `a` and `b`
/// (TOML tables), leaving out the keys `ignored` accepts, with both values (`(not set)` where
/// one has none). `None` when they agree.
pub fn first_difference(
    a: &toml::Value,
    b: &toml::Value,
    ignored: impl Fn(&str) -> bool,
) -> Option<(String, String, String)> {
    fn flatten(prefix: &str, value: &toml::Value, out: &mut std::collections::BTreeMap<String, String>) {
        match value {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    flatten(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let table = |v: &toml::Value| {
        let mut out = std::collections::BTreeMap::new();
        flatten("", v, &mut out);
        out.retain(|k, _| !ignored(k));
        out
    };
    let (ours, theirs) = (table(a), table(b));
    let keys: std::collections::BTreeSet<&String> = ours.keys().chain(theirs.keys()).collect();
    let none = || "(not set)".to_string();
    keys.into_iter().find_map(|k| {
        let (x, y) = (ours.get(k), theirs.get(k));
        (x != y).then(|| (k.clone(), x.cloned().unwrap_or_else(none), y.cloned().unwrap_or_else(none)))
    })
}

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Why a configuration could not be used. Every variant names the file it came from.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("config file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("override `{arg}`: {reason}")]
    Override { arg: String, reason: String },
    #[error("config file {path}")]
    Invalid {
        path: PathBuf,
        #[source]
        source: RangeError,
    },
    /// The schedule does not fit `run.total_env_steps` ([`crate::budget::check_fits`]).
    #[error("config file {path}: {message}")]
    Budget { path: PathBuf, message: String },
}

/// The whole learner configuration, one TOML section per concern.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerConfig {
    /// What is trained, for how long, and where its folder goes.
    pub run: RunConfig,
    /// The actor processes the learner starts and supervises.
    #[serde(default)]
    pub actors: ActorsConfig,
    /// When each part of training happens.
    #[serde(default)]
    pub schedule: ScheduleConfig,
    /// The action-chunk representation (ACR) and its ablation switches.
    #[serde(default)]
    pub acr: crate::repr::AcrConfig,
    /// DynE (`run.representation = "dyne"`): its VAE and action decoder; its chunk length is
    /// `acr.k`.
    #[serde(default)]
    pub dyne: crate::repr::DyneConfig,
    /// CVAE (`run.representation = "cvae"`): HyAR's conditional VAE without its embedding
    /// table, single-step.
    #[serde(default)]
    pub cvae: crate::repr::CvaeConfig,
    /// PLAS (`run.representation = "plas"`): its state-conditioned VAE, single-step.
    #[serde(default)]
    pub plas: crate::repr::PlasConfig,
    /// LASER (`run.representation = "laser"`): its VAE and transition model, single-step.
    #[serde(default)]
    pub laser: crate::repr::LaserConfig,
    /// PGRA (`run.representation = "pgra"`): its inverse-dynamics encoder and action decoder,
    /// single-step.
    #[serde(default)]
    pub pgra: crate::repr::PgraConfig,
    /// MERLION (`run.representation = "merlion"`): its bisimulation encoder, models and decoder,
    /// single-step.
    #[serde(default)]
    pub merlion: crate::repr::MerlionConfig,
    /// The policy's networks, whichever algorithm trains them.
    #[serde(default)]
    pub policy: PolicyConfig,
    /// The policy buffer `D` and the update batches sampled from it.
    #[serde(default)]
    pub replay: ReplayConfig,
    /// TD3 in the latent space (or on raw actions with the identity representation).
    #[serde(default)]
    pub td3: crate::td3::Td3Config,
    /// DDPG (`run.algorithm = "ddpg"`), as TD3 over any representation.
    #[serde(default)]
    pub ddpg: crate::algo::ddpg::DdpgConfig,
    /// SAC (`run.algorithm = "sac"`), with a learned temperature, over any representation.
    #[serde(default)]
    pub sac: crate::algo::sac::SacConfig,
    /// Checkpoints of the whole run (what `--resume` continues from).
    #[serde(default)]
    pub checkpoint: CheckpointConfig,
    /// An external environment stepped by Python actors (`run.env = "gym:<id>"`); absent for
    /// the nine built-in tasks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gym: Option<GymConfig>,
    /// Actors on other hosts: the learner's own Zenoh bridge.
    #[serde(default, skip_serializing_if = "BridgeConfig::is_off")]
    pub bridge: BridgeConfig,
}

/// `[bridge]`: actors on other hosts. With `listen` set, the learner starts `bridge
/// learner-host` beside itself once the run's services exist (restarted if it dies, up to 10
/// times), and each actor host runs `bridge actor-host --run-id <run.name> --host NAME
/// --connect ENDPOINT` and its actors (`deploy/README.md`, "Actors on other hosts"). The
/// actor hosts announce themselves: none is listed here. The bridge's log is the run folder's
/// `bridge.log`, its counters `bridge-stats.json` (every second) and `bridge.jsonl` (its last
/// line when it ends).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeConfig {
    /// Zenoh endpoints the actor hosts connect to, e.g. `["tcp/10.0.0.5:7447"]` (`tcp/…` or
    /// `tls/…`; nothing listens anywhere else). Empty (the default): no bridge.
    pub listen: Vec<String>,
    /// The `bridge` binary. Default: the `bridge` next to the running `learner`.
    pub binary: Option<PathBuf>,
    /// User/password authentication: a file of `user:password` lines the actor hosts must
    /// match (`bridge actor-host --user U --password-file F`).
    pub auth_dictionary: Option<PathBuf>,
    /// TLS (`tls/…` endpoints, mutual): this host's certificate, PEM; needs `tls_private_key`;
    /// the run's CA is read from `ca.pem` beside it, as `bridge certs` writes them.
    pub tls_certificate: Option<PathBuf>,
    /// TLS: the certificate's private key, PEM.
    pub tls_private_key: Option<PathBuf>,
}

impl BridgeConfig {
    pub fn is_off(&self) -> bool {
        *self == Self::default()
    }

    fn validate(&self) -> Result<(), RangeError> {
        for endpoint in &self.listen {
            let ok = (endpoint.starts_with("tcp/") || endpoint.starts_with("tls/")) && endpoint.len() > 4;
            if !ok {
                return Err(RangeError {
                    field: "bridge.listen".into(),
                    expected: "Zenoh endpoints tcp/HOST:PORT or tls/HOST:PORT".into(),
                    found: format!("{endpoint:?}"),
                });
            }
        }
        if self.listen.is_empty() && !self.is_off() {
            return Err(RangeError {
                field: "bridge.listen".into(),
                expected: "at least one endpoint when any other [bridge] field is set".into(),
                found: "[]".into(),
            });
        }
        if self.tls_certificate.is_some() != self.tls_private_key.is_some() {
            return Err(RangeError {
                field: "bridge.tls_private_key".into(),
                expected: "both bridge.tls_certificate and bridge.tls_private_key, or neither".into(),
                found: format!("tls_certificate {:?}, tls_private_key {:?}", self.tls_certificate, self.tls_private_key),
            });
        }
        Ok(())
    }
}

/// The prefix of `run.env` that names an external (gymnasium) environment: `gym:Pusher-v5`.
pub const GYM_PREFIX: &str = "gym:";

/// `[gym]`: an environment that is none of the nine built-in tasks, stepped by the Python actors
/// of `python/acr_actor` (`python -m acr_actor`) through gymnasium. The learner sizes its
/// networks from these fields instead of the task table; `python -m acr_actor spec ENV_ID`
/// prints them for an installed environment, and every actor checks them against its own envs
/// before it acts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GymConfig {
    /// Length of every observation (a flat `Box` observation space). 1..=4096.
    pub obs_dim: usize,
    /// Lower bounds of the `Box` action space, one per action dimension (1..=256 of them).
    pub act_low: Vec<f32>,
    /// Upper bounds of the action space, as many as `act_low`, each above its lower bound.
    pub act_high: Vec<f32>,
    /// The time limit (gymnasium's `max_episode_steps`): the step that reaches it is truncated.
    /// 1..=10^7.
    pub max_episode_steps: u32,
    /// Seconds per environment step (the env's `dt`), for the record; 0 when unknown.
    #[serde(default)]
    pub dt: f64,
    /// The Python interpreter the learner starts its actors with (`<python> -m acr_actor`), one
    /// that has the `acr_actor` package and gymnasium installed. Default `python3`.
    #[serde(default = "GymConfig::default_python")]
    pub python: PathBuf,
}

impl GymConfig {
    fn default_python() -> PathBuf {
        PathBuf::from("python3")
    }
}

/// `[policy]`: the networks of the policy and of the algorithm's critics, whichever algorithm
/// trains them. Until issue 34 this was `td3.hidden`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    /// Width of both hidden layers of the actor and of each critic (TD3: 256). One width for
    /// both layers, not a list: TD3's fast kernel (`td3::fast`) and the actors' policy forward
    /// are built for two hidden layers of one width. 1..=8192.
    pub hidden: usize,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self { hidden: 256 }
    }
}

impl PolicyConfig {
    /// Checks every field's range; errors name the field as `policy.<field>`.
    pub fn validate(&self) -> Result<(), RangeError> {
        check_range("policy.hidden", self.hidden, 1..=8192)
    }
}

/// `[checkpoint]`: when the run's state is saved to `runs/<name>/checkpoints/`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckpointConfig {
    /// `C`: TD3 updates between two checkpoints. Checkpoints are also taken at the end of
    /// stage 1's collection, after pre-training, and when the run ends or is stopped.
    /// 1..=10^9.
    pub interval_updates: u64,
    /// How many of the newest checkpoints are kept. 1..=1000.
    pub keep: u32,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self { interval_updates: 10_000, keep: 3 }
    }
}

/// Which action representation the policy acts through (defined beside the representations,
/// [`crate::repr::RepresentationKind`]).
pub use crate::repr::RepresentationKind;
/// Which algorithm trains the policy (defined beside the algorithms, [`crate::algo::AlgorithmKind`]).
pub use crate::algo::AlgorithmKind;

/// `[run]`: what is trained and for how long.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Name of the run: its folder is `runs/<name>/` unless `--run-dir` says otherwise, and it
    /// is the run id under which the run's iceoryx2 services live (what hand-started actors
    /// pass as `--run-id`). 1 to 40 characters from `a-z`, `0-9`, `-`, `_`.
    #[serde(default = "RunConfig::default_name")]
    pub name: String,
    /// The task, by its CLI name (`reacher-vertical`, …, `pusher`, …, `maze-ultra`).
    pub env: String,
    /// The run seed; every actor's and environment's seed is derived from it.
    #[serde(default)]
    pub seed: u64,
    /// `T_max`: environment steps over the whole run, stage 1's random chunks included. The run
    /// stops at it: chunks are stored and trained on while the run's steps are below it, the one
    /// that reaches it is kept whole, and later ones are dropped (`chunks_past_budget` in
    /// `summary.json`), so a finished run has `T_max ≤ env_steps ≤ T_max + k − 1` whatever the
    /// number of actors and envs. With `schedule.from_budget`, stage 1, pre-training and the
    /// evaluation period follow from it. 1..=10^10.
    #[serde(default = "RunConfig::default_total_env_steps")]
    pub total_env_steps: u64,
    /// `acr` (the paper's method), `identity` (plain TD3 on raw actions), `chunks` (TD3 on
    /// raw `acr.k`-step chunks, no representation: a control), `dyne` (DynE's embedding of
    /// `acr.k`-step chunks, `[dyne]`), `cvae` (HyAR's conditional VAE of single actions,
    /// decoded with the state, `[cvae]`), `plas` (PLAS's, with its fixed range, `[plas]`),
    /// `laser` (LASER's VAE with a transition model, `[laser]`), `pgra` (PGRA's inverse-dynamics
    /// representation, `[pgra]`) or `merlion` (MERLION's single-step bisimulation encoder,
    /// `[merlion]`).
    #[serde(default = "RunConfig::default_representation")]
    pub representation: RepresentationKind,
    /// The RL algorithm that trains the policy over the representation: `td3` (the default,
    /// `[td3]`), `ddpg` (the TD3 repository's `OurDDPG`, `[ddpg]`) or `sac` (SAC with a learned
    /// temperature and a squashed Gaussian policy, `[sac]`).
    #[serde(default = "RunConfig::default_algorithm")]
    pub algorithm: AlgorithmKind,
}

impl RunConfig {
    fn default_name() -> String {
        "acr".to_string()
    }
    fn default_total_env_steps() -> u64 {
        1_000_000
    }
    fn default_representation() -> RepresentationKind {
        RepresentationKind::Acr
    }
    fn default_algorithm() -> AlgorithmKind {
        AlgorithmKind::Td3
    }
}

/// `[actors]`: the actor processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorsConfig {
    /// Actor processes the learner starts as children. 0 means they are started by hand,
    /// elsewhere, with `actor --env … --run-id …`. 0..=64.
    pub processes: u32,
    /// Environments each actor process steps, batched through one policy forward. 1..=256.
    pub envs_per_actor: u32,
    /// The `actor` binary to start. Default: the `actor` next to the running `learner`.
    pub binary: Option<PathBuf>,
    /// Seconds an actor waits for a missing learner before it exits. 1..=3600.
    pub connect_timeout_s: u64,
    /// Restarts of one local actor (after a crash, a kill, an env error) before the run stops
    /// with an error. 0..=10^6; 0 stops the run at the first actor that dies.
    pub max_restarts: u32,
    /// Seconds before the first restart of an actor that died; doubled for each further death
    /// within a minute of its start, up to 30 s. 0..=60.
    pub restart_backoff_s: f64,
}

impl Default for ActorsConfig {
    fn default() -> Self {
        Self {
            processes: 2,
            envs_per_actor: 1,
            binary: None,
            connect_timeout_s: 30,
            max_restarts: 10,
            restart_backoff_s: 1.0,
        }
    }
}

/// `[schedule]`: when each part of training happens (ACR's stage 1, then stage 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    /// Derive the schedule from the budget (default true): the fields of stage 1, pre-training
    /// and evaluation that the config leaves unset (`schedule.random_chunks`,
    /// `schedule.eval_interval`, `acr.pretrain_encoder_steps`, `acr.pretrain_decoder_steps`,
    /// `acr.range_batch_size` with `run.representation = "acr"`; `dyne.vae_steps`,
    /// `dyne.decoder_steps`, `dyne.marginal_batches`, `dyne.stat_samples` with `"dyne"`;
    /// `cvae.pretrain_steps`, `cvae.stat_samples` with `"cvae"`; `plas.pretrain_steps` with
    /// `"plas"`; `laser.pretrain_steps`, `laser.stat_samples` with `"laser"`;
    /// `pgra.pretrain_steps` with `"pgra"`; `merlion.pretrain_encoder_steps`,
    /// `merlion.pretrain_decoder_steps` with `"merlion"`) get
    /// their values from `run.total_env_steps` by the grid's rules (`learner::budget`; the
    /// README of deploy/configs has the table); fields set in the file or by `--set` win. At
    /// 3·10^5 steps and more these are the documented defaults. `false`: the defaults whatever
    /// the budget. The resolved config (`--check`, the run folder's `config.toml`) writes the
    /// derived values out, so a resumed run keeps them when its budget is raised.
    pub from_budget: bool,
    /// Chunks from the uniform random policy that fill `D_r` before pre-training (the paper:
    /// 10^4). Unset, with `schedule.from_budget`: `min(T / 3, schedule.max_random_steps)`
    /// environment steps as chunks of `acr.k` steps (1 for `identity`), at least 2. Stage 1's
    /// random steps (this × the chunk length) must leave stage 2 one TD3 batch of steps:
    /// `random_chunks · k + replay.batch_size ≤ run.total_env_steps`, or the run is refused
    /// naming the fields. 1..=10^7.
    pub random_chunks: u64,
    /// The most random steps the budget's derivation gives stage 1 (`schedule.from_budget`;
    /// unused when `schedule.random_chunks` is set): 40000, the paper's 10^4 chunks of 4
    /// (thrower.toml: 80000, 10^4 chunks of 8). 1..=10^9.
    pub max_random_steps: u64,
    /// Gradient updates per environment step, held by the learner whatever the number of
    /// actors (the paper's loop: 1). 0.001..=64.
    pub replay_ratio: f64,
    /// `P`: TD3 updates between two published weights snapshots. 1..=10^6.
    pub publish_interval: u64,
    /// `E`: environment steps between evaluations (the paper: 5000), counted from the end of
    /// stage 1's collection. An evaluation that falls due waits until the learner has done the
    /// updates the replay ratio owes for the steps up to it, so that it never evaluates a policy
    /// that lags the actors (the actors go on meanwhile, within `schedule.max_lead_steps`).
    /// Unset, with `schedule.from_budget`: `clamp(T / 20, 1000, 5000)`. 1..=10^9.
    pub eval_interval: u64,
    /// Episodes per evaluation, without exploration noise (the paper: 10). 1..=1000.
    pub eval_episodes: u32,
    /// How many environment steps the actors may run ahead of `updates / replay_ratio` before
    /// the learner pauses them (and behind which it lets them go again). 1..=10^7.
    pub max_lead_steps: u64,
    /// Seconds between two lines of `metrics.jsonl` (and progress lines). 0.1..=3600.
    pub metrics_interval_s: f64,
    /// Stage 1's random chunks (and plain TD3's random start-up steps): each chunk shrunk
    /// towards the action box's centre by a factor log-uniform in `[random_scale_min, 1]`, so
    /// that `D_r` holds gentle chunks as well as harsh ones. 1: the paper's uniform random
    /// policy. 0.001..=1.
    pub random_scale_min: f64,
    /// Whether the policy buffer `D` also holds stage 1's random chunks: `auto` (default) as
    /// the representation has it (plain TD3 and the raw-chunk control learn from their random
    /// start-up steps, as the official TD3 does; a learned representation's stay in `D_r`),
    /// `all` (a learned representation's `D_r` is copied into `D` at the start of stage 2, each
    /// chunk with its latent under the pre-trained encoder, standardised with stage 1's range)
    /// or `none` (`D` holds stage 2's chunks only, plain TD3's too). See [`RandomInPolicyBuffer`].
    pub random_in_policy_buffer: RandomInPolicyBuffer,
    /// The divergence guard (`service::guard`): refusals of one part in a row (TD3's critic or
    /// actor steps with a non-finite loss or gradient, representation updates undone for a
    /// non-finite loss or range, snapshots with a non-finite value) after which the run stops
    /// with an error, its newest checkpoint the last good state. 1..=10^9.
    pub max_refused_in_a_row: u64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            from_budget: true,
            random_chunks: 10_000,
            max_random_steps: crate::budget::PAPER_RANDOM_STEPS,
            replay_ratio: 1.0,
            publish_interval: 50,
            eval_interval: 5_000,
            eval_episodes: 10,
            max_lead_steps: 1_000,
            metrics_interval_s: 2.0,
            random_scale_min: 1.0,
            random_in_policy_buffer: RandomInPolicyBuffer::Auto,
            max_refused_in_a_row: 100,
        }
    }
}

/// `schedule.random_in_policy_buffer`: which of stage 1's random chunks the policy buffer `D`
/// holds (issue 33, "parity of the buffers": plain TD3's critic sees its random steps from the
/// first update, ACR's did not).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RandomInPolicyBuffer {
    /// As the representation has it ([`crate::repr::Representation::random_chunk_latent`]).
    Auto,
    /// Every random chunk, a learned representation's encoded once it is pre-trained.
    All,
    /// None of them.
    None,
}

impl LearnerConfig {
    /// The config section of the run's algorithm (`run.algorithm`): one arm per algorithm.
    pub fn algorithm_section(&self) -> &dyn crate::algo::Section {
        match self.run.algorithm {
            AlgorithmKind::Td3 => &self.td3,
            AlgorithmKind::Ddpg => &self.ddpg,
            AlgorithmKind::Sac => &self.sac,
        }
    }

    /// The representations' config sections (`[acr]`, `[dyne]`, `[cvae]`, `[plas]`, `[laser]`,
    /// `[pgra]`, `[merlion]`), for
    /// [`crate::repr::build`].
    pub fn repr_sections(&self) -> crate::repr::Sections {
        crate::repr::Sections {
            acr: self.acr.clone(),
            dyne: self.dyne.clone(),
            cvae: self.cvae.clone(),
            plas: self.plas.clone(),
            laser: self.laser.clone(),
            pgra: self.pgra.clone(),
            merlion: self.merlion.clone(),
        }
    }

    /// The Gaussian exploration noise the actors add at acting time, and its unit, as the
    /// run's algorithm sets it (TD3: `td3.exploration_noise` in `td3.noise_unit`).
    pub fn acting_noise(&self) -> (f32, crate::td3::NoiseUnit) {
        self.algorithm_section().acting_noise()
    }

    /// Reads `path`, applies `--set section.field=value` overrides, derives what the budget
    /// gives ([`Self::from_toml`]), validates every field and checks that the schedule fits the
    /// budget ([`crate::budget::check_fits`]): the config a run starts (or is checked) with.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        let config = Self::from_toml(&text, overrides, path)?;
        crate::budget::check_fits(&config.budget_inputs()).map_err(|message| ConfigError::Budget { path: path.to_path_buf(), message })?;
        Ok(config)
    }

    /// Parses a config from TOML text; `origin` names it in errors. With
    /// `schedule.from_budget` (the default) the fields of [`crate::budget::DERIVED_FIELDS`]
    /// that neither the text nor an override sets take the values the budget gives
    /// ([`Self::derived_schedule`]). Every field is range-checked; whether the schedule fits
    /// the budget is not (that is [`Self::load`]'s): this also reads the configs stored in run
    /// folders and checkpoints, which an earlier build may have written with a schedule that
    /// does not fit, and which can still be evaluated, exported and compared.
    pub fn from_toml(text: &str, overrides: &[String], origin: &Path) -> Result<Self, ConfigError> {
        let parse_error =
            |message: String| ConfigError::Parse { path: origin.to_path_buf(), message };
        // TOML's own message, with its line and caret (several lines).
        let mut table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| parse_error(format!("\n{}", e.to_string().trim_end())))?;
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        // A field an override set is blamed on that `--set` (the last one that set it).
        let blamed = |field: &str| {
            overrides.iter().rev().find(|arg| arg.split_once('=').is_some_and(|(key, _)| key.trim() == field))
        };
        if let Some((old, new, when)) = MOVED.iter().find(|(old, ..)| is_set(&table, old)) {
            let reason = moved_message(old, new, when);
            return Err(match blamed(old) {
                Some(arg) => ConfigError::Override { arg: arg.clone(), reason },
                None => parse_error(reason),
            });
        }
        let merged = toml::to_string(&table).expect("a parsed TOML table serialises");
        let de = toml::Deserializer::parse(&merged)
            .map_err(|e| parse_error(e.message().to_string()))?;
        let mut config: Self = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            let message = e.into_inner().message().to_string();
            match blamed(&field) {
                Some(arg) => ConfigError::Override { arg: arg.clone(), reason: format!("field `{field}`: {message}") },
                None => parse_error(format!("field `{field}`: {message}")),
            }
        })?;
        if config.schedule.from_budget {
            for derived in config.derived_schedule() {
                if !is_set(&table, derived.key) {
                    config.set_derived(derived);
                }
            }
        }
        config.validate().map_err(|source| match blamed(&source.field) {
            Some(arg) => ConfigError::Override { arg: arg.clone(), reason: source.to_string() },
            None => ConfigError::Invalid { path: origin.to_path_buf(), source },
        })?;
        Ok(config)
    }

    /// The schedule this config's budget, representation, `acr.k` and
    /// `schedule.max_random_steps` give ([`crate::budget::derive`]), whether or not it uses it.
    pub fn derived_schedule(&self) -> Vec<crate::budget::Derived> {
        crate::budget::derive(self.run.total_env_steps, self.run.representation, self.acr.k, self.schedule.max_random_steps)
    }

    /// What [`crate::budget::check_fits`] decides from.
    pub fn budget_inputs(&self) -> crate::budget::Inputs {
        crate::budget::Inputs {
            total_env_steps: self.run.total_env_steps,
            representation: self.run.representation,
            k: self.acr.k,
            random_chunks: self.schedule.random_chunks,
            max_random_steps: self.schedule.max_random_steps,
            batch_size: self.replay.batch_size,
        }
    }

    /// Sets the field `derived` names.
    fn set_derived(&mut self, derived: crate::budget::Derived) {
        let (v, n) = (derived.value, derived.value as usize);
        match derived.key {
            "schedule.random_chunks" => self.schedule.random_chunks = v,
            "schedule.eval_interval" => self.schedule.eval_interval = v,
            "acr.pretrain_encoder_steps" => self.acr.pretrain_encoder_steps = n,
            "acr.pretrain_decoder_steps" => self.acr.pretrain_decoder_steps = n,
            "acr.range_batch_size" => self.acr.range_batch_size = n,
            "dyne.vae_steps" => self.dyne.vae_steps = n,
            "dyne.decoder_steps" => self.dyne.decoder_steps = n,
            "dyne.marginal_batches" => self.dyne.marginal_batches = n,
            "dyne.stat_samples" => self.dyne.stat_samples = n,
            "cvae.pretrain_steps" => self.cvae.pretrain_steps = n,
            "cvae.stat_samples" => self.cvae.stat_samples = n,
            "plas.pretrain_steps" => self.plas.pretrain_steps = n,
            "laser.pretrain_steps" => self.laser.pretrain_steps = n,
            "laser.stat_samples" => self.laser.stat_samples = n,
            "pgra.pretrain_steps" => self.pgra.pretrain_steps = n,
            "merlion.pretrain_encoder_steps" => self.merlion.pretrain_encoder_steps = n,
            "merlion.pretrain_decoder_steps" => self.merlion.pretrain_decoder_steps = n,
            other => unreachable!("budget::derive gives no field {other}"),
        }
    }

    /// Checks every field's range; the first field out of range is reported.
    pub fn validate(&self) -> Result<(), RangeError> {
        let run = &self.run;
        if protocol::ids::RunId::new(run.name.clone()).is_err() {
            return Err(RangeError {
                field: "run.name".into(),
                expected: format!(
                    "1 to {} characters from a-z, 0-9, `-`, `_`",
                    protocol::ids::MAX_RUN_ID_LEN
                ),
                found: format!("{:?}", run.name),
            });
        }
        self.env_spec()?;
        check_range("run.total_env_steps", run.total_env_steps, 1..=10_000_000_000)?;
        check_range("actors.processes", self.actors.processes, 0..=64)?;
        check_range("actors.envs_per_actor", self.actors.envs_per_actor, 1..=256)?;
        let s = &self.schedule;
        check_range("schedule.random_chunks", s.random_chunks, 1..=10_000_000)?;
        check_range("schedule.max_random_steps", s.max_random_steps, 1..=1_000_000_000)?;
        check_range("schedule.replay_ratio", s.replay_ratio, 0.001..=64.0)?;
        check_range("schedule.publish_interval", s.publish_interval, 1..=1_000_000)?;
        check_range("schedule.eval_interval", s.eval_interval, 1..=1_000_000_000)?;
        check_range("schedule.eval_episodes", s.eval_episodes, 1..=1000)?;
        check_range("schedule.max_lead_steps", s.max_lead_steps, 1..=10_000_000)?;
        check_range("schedule.random_scale_min", s.random_scale_min, 0.001..=1.0)?;
        check_range("schedule.metrics_interval_s", s.metrics_interval_s, 0.1..=3600.0)?;
        check_range("schedule.max_refused_in_a_row", s.max_refused_in_a_row, 1..=1_000_000_000)?;
        check_range("actors.connect_timeout_s", self.actors.connect_timeout_s, 1..=3600)?;
        check_range("actors.max_restarts", self.actors.max_restarts, 0..=1_000_000)?;
        check_range("actors.restart_backoff_s", self.actors.restart_backoff_s, 0.0..=60.0)?;
        check_range("checkpoint.interval_updates", self.checkpoint.interval_updates, 1..=1_000_000_000)?;
        check_range("checkpoint.keep", self.checkpoint.keep, 1..=1000)?;
        self.acr.validate()?;
        self.dyne.validate()?;
        crate::repr::cond_vae::VaeSpec::validate(&self.cvae)?;
        crate::repr::cond_vae::VaeSpec::validate(&self.plas)?;
        crate::repr::cond_vae::VaeSpec::validate(&self.laser)?;
        self.pgra.validate()?;
        self.merlion.validate()?;
        self.policy.validate()?;
        self.replay.validate()?;
        self.td3.validate()?;
        self.ddpg.validate()?;
        self.sac.validate()?;
        self.bridge.validate()?;
        // Until `D` holds one batch no update can run, so the actors must be allowed that far.
        if (s.max_lead_steps as usize) < self.replay.batch_size {
            return Err(RangeError {
                field: "schedule.max_lead_steps".into(),
                expected: format!("at least replay.batch_size ({})", self.replay.batch_size),
                found: s.max_lead_steps.to_string(),
            });
        }
        Ok(())
    }

    /// The environment the run trains on: a row of the task table, or the `[gym]` section's
    /// spaces for `run.env = "gym:<id>"`. The error names the field that is wrong.
    pub fn env_spec(&self) -> Result<protocol::tasks::EnvSpec, RangeError> {
        let env = &self.run.env;
        let Some(id) = env.strip_prefix(GYM_PREFIX) else {
            if self.gym.is_some() {
                return Err(RangeError {
                    field: "gym".into(),
                    expected: format!("no [gym] section with a built-in task (it is for run.env = \"{GYM_PREFIX}<id>\")"),
                    found: format!("a [gym] section with run.env = {env:?}"),
                });
            }
            return protocol::tasks::spec(env).map_err(|_| RangeError {
                field: "run.env".into(),
                expected: format!(
                    "one of {}, or \"{GYM_PREFIX}<id>\" with a [gym] section",
                    protocol::tasks::TASK_NAMES.join(", ")
                ),
                found: format!("{env:?}"),
            });
        };
        let bad = |field: &str, expected: &str, found: String| RangeError { field: field.into(), expected: expected.into(), found };
        if id.is_empty() || id.len() > 200 || !id.chars().all(|c| c.is_ascii_graphic()) {
            return Err(bad("run.env", "a gymnasium id after `gym:` (1 to 200 printable ASCII characters, no spaces), such as gym:Pusher-v5", format!("{env:?}")));
        }
        let Some(gym) = &self.gym else {
            return Err(bad(
                "gym",
                "a [gym] section with obs_dim, act_low, act_high and max_episode_steps (`python -m acr_actor spec ENV_ID` prints it)",
                format!("run.env = {env:?} and no [gym] section"),
            ));
        };
        check_range("gym.obs_dim", gym.obs_dim, 1..=protocol::Dims::MAX_OBS_DIM as usize)?;
        check_range("gym.act_low", gym.act_low.len(), 1..=protocol::Dims::MAX_ACT_DIM as usize)?;
        if gym.act_high.len() != gym.act_low.len() {
            return Err(bad("gym.act_high", &format!("{} bounds, as many as gym.act_low", gym.act_low.len()), gym.act_high.len().to_string()));
        }
        if let Some(i) = (0..gym.act_low.len())
            .find(|&i| !(gym.act_low[i].is_finite() && gym.act_high[i].is_finite() && gym.act_low[i] < gym.act_high[i]))
        {
            return Err(bad(
                "gym.act_high",
                "finite bounds with act_low[i] < act_high[i] for every i",
                format!("act_low[{i}] = {}, act_high[{i}] = {}", gym.act_low[i], gym.act_high[i]),
            ));
        }
        check_range("gym.max_episode_steps", gym.max_episode_steps, 1..=10_000_000)?;
        if !(gym.dt.is_finite() && gym.dt >= 0.0) {
            return Err(bad("gym.dt", "a finite number of seconds ≥ 0", gym.dt.to_string()));
        }
        Ok(protocol::tasks::EnvSpec {
            name: env.clone(),
            obs_dim: gym.obs_dim,
            act_dim: gym.act_low.len(),
            act_low: gym.act_low.clone(),
            act_high: gym.act_high.clone(),
            max_episode_steps: gym.max_episode_steps,
            timestep: gym.dt,
            frame_skip: 1,
            dt: gym.dt,
        })
    }

    /// True for a run on an external environment (`run.env = "gym:<id>"`, Python actors).
    pub fn is_gym(&self) -> bool {
        self.run.env.starts_with(GYM_PREFIX)
    }

    /// The fields that must be the same for `--resume` to continue a run: everything but
    /// `[actors]`, `[checkpoint]`, `run.total_env_steps` (a run may be extended),
    /// `schedule.metrics_interval_s` and the fields the run's representation does not read
    /// ([`unread_by_both`]). Returns the first field that differs, with both values
    /// (`self` is the checkpoint's config).
    pub fn resume_mismatch(&self, config: &LearnerConfig) -> Option<(String, String, String)> {
        let value = |c: &LearnerConfig| toml::Value::try_from(c).expect("the config serialises");
        let (ours, theirs) = (value(self), value(config));
        first_difference(&ours, &theirs, |k| resume_may_change(k) || unread_by_both(&ours, &theirs, k))
    }

    /// The resolved configuration as TOML, every default written out.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("the config serialises to TOML")
    }
}

/// Whether the parsed table (the file with its overrides) sets the dotted field `key`.
fn is_set(table: &toml::Table, key: &str) -> bool {
    let (sections, field) = key.rsplit_once('.').unwrap_or(("", key));
    let mut current = table;
    for section in sections.split('.').filter(|s| !s.is_empty()) {
        match current.get(section) {
            Some(toml::Value::Table(t)) => current = t,
            _ => return false,
        }
    }
    current.contains_key(field)
}

/// Applies one `section.field=value` override to the parsed table. The value is read as a
/// TOML value (`3`, `1e-3`, `true`, `"x"`); anything that is not one is taken as a string.
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let bad = |reason: &str| ConfigError::Override { arg: arg.to_string(), reason: reason.to_string() };
    let (key, raw) = arg.split_once('=').ok_or_else(|| bad("expected `section.field=value`"))?;
    let path: Vec<&str> = key.trim().split('.').collect();
    if path.iter().any(|p| p.is_empty()) {
        return Err(bad("expected a dotted field name like `replay.batch_size`"));
    }
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let (last, sections) = path.split_last().expect("split yields at least one part");
    let mut current = table;
    for section in sections {
        let entry = current
            .entry(section.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        current = entry.as_table_mut().ok_or_else(|| bad(&format!("`{section}` is not a section")))?;
    }
    current.insert(last.to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[run]\nenv = \"pusher\"\n";

    /// The error with its sources, as the binary prints it (`a: b: c`).
    fn chain(err: ConfigError) -> String {
        let mut text = err.to_string();
        let mut source = std::error::Error::source(&err);
        while let Some(e) = source {
            text.push_str(": ");
            text.push_str(&e.to_string());
            source = e.source();
        }
        text
    }

    fn parse(text: &str, overrides: &[&str]) -> Result<LearnerConfig, ConfigError> {
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        LearnerConfig::from_toml(text, &overrides, Path::new("test.toml"))
    }

    const GYM: &str = "[run]\nenv = \"gym:Pusher-v5\"\n[gym]\nobs_dim = 23\nact_low = [-2.0, -2.0]\nact_high = [2.0, 2.0]\nmax_episode_steps = 100\n";

    #[test]
    fn a_gym_env_takes_its_sizes_from_the_gym_section_and_bad_ones_are_named() {
        let config = parse(GYM, &[]).unwrap();
        assert!(config.is_gym());
        let env = config.env_spec().unwrap();
        assert_eq!((env.name.as_str(), env.obs_dim, env.act_dim, env.max_episode_steps), ("gym:Pusher-v5", 23, 2, 100));
        assert_eq!(config.gym.as_ref().unwrap().python, PathBuf::from("python3"));
        // The section round-trips through the run folder's config.toml.
        assert_eq!(parse(&config.to_toml(), &[]).unwrap(), config);
        let cases: [(&str, &str); 5] = [
            ("[run]\nenv = \"gym:Pusher-v5\"\n", "field `gym`: expected a [gym] section"),
            ("[run]\nenv = \"gym:\"\n", "field `run.env`: expected a gymnasium id"),
            (&MINIMAL.replace("pusher", "pusher\"\n[gym]\nobs_dim = 1\nact_low = [0.0]\nact_high = [1.0]\nmax_episode_steps = 1\n#"), "field `gym`: expected no [gym] section with a built-in task"),
            (&GYM.replace("act_high = [2.0, 2.0]", "act_high = [2.0]"), "field `gym.act_high`: expected 2 bounds"),
            (&GYM.replace("act_high = [2.0, 2.0]", "act_high = [2.0, -3.0]"), "act_low[1] = -2, act_high[1] = -3"),
        ];
        for (text, message) in cases {
            let err = chain(parse(text, &[]).unwrap_err());
            assert!(err.contains(message), "{text}: {err}");
        }
        let err = chain(parse("[run]\nenv = \"pushr\"\n", &[]).unwrap_err());
        assert!(err.contains("or \"gym:<id>\" with a [gym] section"), "{err}");
    }

    #[test]
    fn a_bridge_section_reads_back_and_bad_ones_are_named() {
        let config = parse(MINIMAL, &["bridge.listen=[\"tcp/127.0.0.1:7447\"]"]).unwrap();
        assert_eq!(config.bridge.listen, ["tcp/127.0.0.1:7447"]);
        assert_eq!(parse(&config.to_toml(), &[]).unwrap(), config);
        // Off by default, and then not written into the resolved config.
        assert!(parse(MINIMAL, &[]).unwrap().bridge.is_off());
        assert!(!parse(MINIMAL, &[]).unwrap().to_toml().contains("[bridge]"));
        let err = chain(parse(MINIMAL, &["bridge.listen=[\"10.0.0.5:7447\"]"]).unwrap_err());
        assert!(err.contains("bridge.listen") && err.contains("tcp/HOST:PORT"), "{err}");
        let err = chain(parse(MINIMAL, &["bridge.listen=[\"tls/h:1\"]", "bridge.tls_certificate=\"c.pem\""]).unwrap_err());
        assert!(err.contains("bridge.tls_private_key"), "{err}");
        let err = chain(parse(MINIMAL, &["bridge.auth_dictionary=\"u.txt\""]).unwrap_err());
        assert!(err.contains("bridge.listen") && err.contains("at least one endpoint"), "{err}");
    }

    #[test]
    fn a_minimal_config_takes_the_documented_defaults() {
        let config = parse(MINIMAL, &[]).unwrap();
        assert_eq!(config.run.name, "acr");
        assert_eq!(config.actors, ActorsConfig::default());
        assert_eq!(config.schedule.random_chunks, 10_000);
        assert_eq!(config.schedule.replay_ratio, 1.0);
    }

    #[test]
    fn the_resolved_config_reads_back_as_itself() {
        let config = parse(MINIMAL, &["run.seed=7", "schedule.replay_ratio=0.25"]).unwrap();
        let again = parse(&config.to_toml(), &[]).unwrap();
        assert_eq!(config, again);
    }

    #[test]
    fn overrides_parse_toml_values_and_create_sections() {
        let config =
            parse(MINIMAL, &["actors.processes=0", "schedule.replay_ratio=1e-2", "run.env=thrower"])
                .unwrap();
        assert_eq!(config.actors.processes, 0);
        assert_eq!(config.schedule.replay_ratio, 0.01);
        assert_eq!(config.run.env, "thrower");
    }

    #[test]
    fn an_unknown_field_is_named_with_its_section() {
        let err = parse("[run]\nenv = \"pusher\"\n[schedule]\nreplay_ration = 1.0\n", &[])
            .unwrap_err()
            .to_string();
        assert!(err.contains("schedule") && err.contains("replay_ration"), "{err}");
        assert!(err.contains("test.toml"), "{err}");
    }

    #[test]
    fn a_missing_required_field_is_named() {
        let err = parse("[run]\nseed = 1\n", &[]).unwrap_err().to_string();
        assert!(err.contains("env"), "{err}");
    }

    #[test]
    fn out_of_range_values_name_field_expected_and_found() {
        let err = chain(parse(MINIMAL, &["schedule.eval_episodes=0"]).unwrap_err());
        assert!(err.contains("schedule.eval_episodes") && err.contains("1..=1000") && err.contains("found 0"), "{err}");
        let err = chain(parse(MINIMAL, &["run.name=\"Has Spaces\""]).unwrap_err());
        assert!(err.contains("run.name"), "{err}");
    }

    #[test]
    fn an_override_is_blamed_on_its_set_and_a_toml_error_keeps_its_caret() {
        let err = parse(MINIMAL, &["policy.hiden=3"]).unwrap_err().to_string();
        assert!(err.starts_with("override `policy.hiden=3`") && err.contains("unknown field `hiden`"), "{err}");
        assert!(!err.contains("test.toml"), "{err}");
        let err = parse(MINIMAL, &["replay.batch_size=0"]).unwrap_err().to_string();
        assert!(err.starts_with("override `replay.batch_size=0`") && err.contains("replay.batch_size"), "{err}");
        // A field the file got wrong stays the file's, whatever else was overridden.
        let err = chain(parse("[run]\nenv = \"pusher\"\n[replay]\nbatch_size = 0\n", &["run.seed=4"]).unwrap_err());
        assert!(err.contains("test.toml") && err.contains("replay.batch_size"), "{err}");
        let err = parse("[run]\nenv = \"pusher\"\nseed = = 3\n", &[]).unwrap_err().to_string();
        assert!(err.contains("line 3") && err.contains("seed = = 3") && err.contains('^'), "{err}");
        assert!(err.lines().count() >= 4, "TOML's message keeps its lines: {err}");
    }

    #[test]
    fn a_syntax_error_names_the_file() {
        let err = parse("[run\nenv = 1", &[]).unwrap_err().to_string();
        assert!(err.starts_with("config file test.toml"), "{err}");
    }

    /// `(random_chunks, eval_interval, T_E, T_D, range batch)`.
    fn schedule_of(c: &LearnerConfig) -> (u64, u64, usize, usize, usize) {
        (c.schedule.random_chunks, c.schedule.eval_interval, c.acr.pretrain_encoder_steps, c.acr.pretrain_decoder_steps, c.acr.range_batch_size)
    }

    #[test]
    fn the_schedule_a_config_leaves_unset_is_derived_from_its_budget() {
        // 3000 steps of thrower's k = 8: 1000 random steps, the floors of the rest.
        let thrower = "[run]\nenv = \"thrower\"\ntotal_env_steps = 3000\n[acr]\nk = 8\n";
        let config = parse(thrower, &[]).unwrap();
        assert!(config.schedule.from_budget);
        assert_eq!(schedule_of(&config), (125, 1000, 500, 500, 1000));
        // The budget may come from --set, and a task config's cap on the random steps counts.
        let config = parse(&thrower.replace("3000", "1000000"), &["run.total_env_steps=30000", "schedule.max_random_steps=80000"]).unwrap();
        assert_eq!(schedule_of(&config), (1250, 1500, 1500, 1500, 1000));
        let config = parse(&thrower.replace("3000", "1000000"), &["schedule.max_random_steps=80000"]).unwrap();
        assert_eq!(schedule_of(&config), (10_000, 5000, 10_000, 10_000, 10_000), "thrower.toml's paper values at 1M");
        // What the file or an override sets wins, field by field.
        let config = parse(&format!("{thrower}pretrain_encoder_steps = 77\n"), &["schedule.eval_interval=1234"]).unwrap();
        assert_eq!(schedule_of(&config), (125, 1234, 77, 500, 1000));
        // Off: the documented defaults whatever the budget.
        let config = parse(&format!("{thrower}[schedule]\nfrom_budget = false\n"), &["run.total_env_steps=500000"]).unwrap();
        assert_eq!(schedule_of(&config), (10_000, 5000, 10_000, 10_000, 10_000));
        // Another representation's pre-training fields are left at their defaults.
        let config = parse(thrower, &["run.representation=\"identity\""]).unwrap();
        assert_eq!(schedule_of(&config), (1000, 1000, 10_000, 10_000, 10_000));
        assert_eq!((config.dyne.vae_steps, config.dyne.decoder_steps), (3900, 10_000));
        let config = parse(thrower, &["run.representation=\"dyne\""]).unwrap();
        assert_eq!(schedule_of(&config), (125, 1000, 10_000, 10_000, 10_000));
        assert_eq!(
            (config.dyne.vae_steps, config.dyne.decoder_steps, config.dyne.marginal_batches, config.dyne.stat_samples),
            (195, 500, 50, 1000)
        );
        // The resolved config has them written out: read back, and with its budget raised, it
        // keeps them (what a resumed run does).
        let config = parse(thrower, &[]).unwrap();
        let again = parse(&config.to_toml(), &["run.total_env_steps=1000000"]).unwrap();
        assert_eq!(schedule_of(&again), schedule_of(&config));
        assert_eq!(config.resume_mismatch(&again), None);
    }

    #[test]
    fn the_defaults_are_what_the_budget_gives_at_the_papers_scale() {
        // Without the derivation a config gets the defaults; at 10^6 steps the derivation gives
        // the same, for every representation, every field (so the task configs leave them out).
        for kind in ["acr", "identity", "chunks", "dyne", "cvae", "plas", "laser", "pgra", "merlion"] {
            let off = parse(MINIMAL, &["schedule.from_budget=false", &format!("run.representation=\"{kind}\"")]).unwrap();
            let on = parse(MINIMAL, &[&format!("run.representation=\"{kind}\"")]).unwrap();
            assert_eq!(off.schedule.max_random_steps, crate::budget::PAPER_RANDOM_STEPS);
            if ["identity", "cvae", "plas", "laser", "pgra", "merlion"].contains(&kind) {
                // Plain TD3 (and the single-step CVAE and PLAS) get the same random steps as
                // ACR: 40000 of one step; their own derived fields are their defaults.
                assert_eq!(on.schedule.random_chunks, 40_000);
                assert_eq!((on.cvae.pretrain_steps, on.cvae.stat_samples), (off.cvae.pretrain_steps, off.cvae.stat_samples));
                assert_eq!(on.plas.pretrain_steps, off.plas.pretrain_steps);
                assert_eq!((on.laser.pretrain_steps, on.laser.stat_samples), (off.laser.pretrain_steps, off.laser.stat_samples));
                assert_eq!(on.pgra.pretrain_steps, off.pgra.pretrain_steps);
                assert_eq!((on.merlion.pretrain_encoder_steps, on.merlion.pretrain_decoder_steps), (off.merlion.pretrain_encoder_steps, off.merlion.pretrain_decoder_steps));
                assert_eq!(first_difference(&toml::Value::try_from(&off).unwrap(), &toml::Value::try_from(&on).unwrap(), |k| k == "schedule.from_budget").unwrap().0, "schedule.random_chunks");
                continue;
            }
            assert_eq!(off.resume_mismatch(&on), None, "{kind}");
            assert_eq!(on.derived_schedule().len(), if kind == "acr" { 5 } else if kind == "dyne" { 6 } else { 2 });
        }
    }

    #[test]
    fn a_schedule_that_cannot_fit_its_budget_is_refused_when_loaded_naming_the_fields() {
        let dir = std::env::temp_dir().join(format!("acr-config-fit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("short.toml");
        std::fs::write(&path, "[run]\nenv = \"thrower\"\ntotal_env_steps = 3000\n[acr]\nk = 8\n[schedule]\nrandom_chunks = 10000\n").unwrap();
        let err = chain(LearnerConfig::load(&path, &[]).unwrap_err());
        assert!(err.starts_with(&format!("config file {}: the schedule does not fit run.total_env_steps = 3000", path.display())), "{err}");
        assert!(err.contains("schedule.random_chunks = 10000 × acr.k = 8 = 80000") && err.contains("replay.batch_size = 100"), "{err}");
        assert!(err.contains("need 80100 environment steps, 77100 more than run.total_env_steps"), "{err}");
        assert!(err.contains("derives it from the budget: 125"), "{err}");
        // The same schedule is read (not refused) where a stored config is read back...
        assert!(LearnerConfig::from_toml(&std::fs::read_to_string(&path).unwrap(), &[], &path).is_ok());
        // ... and fits with a budget that holds it.
        assert!(LearnerConfig::load(&path, &["run.total_env_steps=80100".into()]).is_ok());
        assert!(LearnerConfig::load(&path, &["run.total_env_steps=80099".into()]).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A run folder's `config.toml` written by a build before `schedule.from_budget` existed
    /// (a grid cell of deploy/results): read as it was, every derived field as written, and a
    /// resume with it (its budget raised, or the switch given either way) matches the
    /// checkpoint's copy of it. It predates issue 34 too, so it is read as committed results
    /// are, its moved fields renamed ([`rename_moved`]); as it is, it is refused with the hint.
    #[test]
    fn a_config_written_before_the_budget_switch_reads_and_resumes_as_it_was() {
        let committed = include_str!("../../deploy/results/issue33/issue33-parity/cells/maze-medium/td3/seed-101/config.toml");
        let err = chain(parse(committed, &[]).unwrap_err());
        assert!(err.contains("`td3.hidden` moved to `policy.hidden` (issue 34)"), "{err}");
        let mut old: toml::Table = committed.parse().unwrap();
        assert_eq!(rename_moved(&mut old), 3);
        let text = &toml::to_string(&old).unwrap();
        assert!(!text.contains("from_budget") && !text.contains("max_random_steps"));
        let stored = parse(text, &[]).unwrap();
        let int = |section: &str, key: &str| old[section][key].as_integer().unwrap() as u64;
        assert_eq!(
            schedule_of(&stored),
            (
                int("schedule", "random_chunks"),
                int("schedule", "eval_interval"),
                int("acr", "pretrain_encoder_steps") as usize,
                int("acr", "pretrain_decoder_steps") as usize,
                int("acr", "range_batch_size") as usize
            )
        );
        for sets in [&["run.total_env_steps=2000000"][..], &["schedule.from_budget=false"], &["schedule.from_budget=true", "run.total_env_steps=7"]] {
            let resumed = parse(text, sets).unwrap();
            assert_eq!(stored.resume_mismatch(&resumed), None, "{sets:?}");
        }
        // Resolved again, every field it has keeps its value; the switch is added.
        let resolved: toml::Table = stored.to_toml().parse().unwrap();
        assert!(is_set(&resolved, "schedule.from_budget") && !is_set(&old, "schedule.from_budget"));
        assert_eq!(first_difference(&toml::Value::Table(old.clone()), &toml::Value::Table(resolved), |k| !is_set(&old, k)), None);
    }

    #[test]
    fn resume_allows_a_longer_budget_but_not_another_task() {
        let config = parse(MINIMAL, &[]).unwrap();
        let longer = parse(MINIMAL, &["run.total_env_steps=5000000", "actors.processes=0", "checkpoint.keep=9"]).unwrap();
        assert_eq!(config.resume_mismatch(&longer), None);
        let other = parse(MINIMAL, &["run.env=thrower"]).unwrap();
        let (field, ours, theirs) = config.resume_mismatch(&other).unwrap();
        assert_eq!(field, "run.env");
        assert!(ours.contains("pusher") && theirs.contains("thrower"), "{ours} {theirs}");
        let narrower = parse(MINIMAL, &["policy.hidden=64"]).unwrap();
        assert_eq!(config.resume_mismatch(&narrower).unwrap().0, "policy.hidden");
    }

    /// ACR's own fields stop a resume of an ACR run only: a TD3 run does not read them.
    #[test]
    fn resume_ignores_fields_the_representation_does_not_read() {
        for key in READ_ONLY_BY_ACR {
            let set = format!("{key}=0.5");
            let td3 = parse(MINIMAL, &["run.representation=\"identity\""]).unwrap();
            let moved = parse(MINIMAL, &["run.representation=\"identity\"", &set]).unwrap();
            assert_eq!(td3.resume_mismatch(&moved), None, "{key}");
            let acr = parse(MINIMAL, &["run.representation=\"acr\""]).unwrap();
            let moved = parse(MINIMAL, &["run.representation=\"acr\"", &set]).unwrap();
            assert_eq!(acr.resume_mismatch(&moved).map(|m| m.0).as_deref(), Some(key), "{key}");
        }
    }

    #[test]
    fn the_moved_fields_are_refused_naming_their_new_place_in_a_file_and_an_override() {
        for (old, new, _) in MOVED {
            let (section, field) = old.split_once('.').unwrap();
            let hint = format!("`{old}` moved to `{new}` (issue 34)");
            // In the file: the file is blamed, with the hint.
            let text = format!("{MINIMAL}[{section}]\n{field} = 64\n");
            let err = chain(parse(&text, &["run.seed=4"]).unwrap_err());
            assert!(err.starts_with("config file test.toml: ") && err.contains(&hint), "{err}");
            assert!(err.contains(&format!("--set {new}=")), "{err}");
            // By `--set`: the override is blamed, with the hint.
            let arg = format!("{old}=64");
            let err = chain(parse(MINIMAL, &[&arg]).unwrap_err());
            assert!(err.starts_with(&format!("override `{arg}`: ")) && err.contains(&hint), "{err}");
            assert!(!err.contains("test.toml"), "{err}");
            // The new place reads.
            let config = parse(MINIMAL, &[&format!("{new}=64")]).unwrap();
            let value = match *new {
                "policy.hidden" => config.policy.hidden,
                "replay.batch_size" => config.replay.batch_size,
                "replay.buffer_size" => config.replay.buffer_size,
                other => panic!("a moved field without a check: {other}"),
            };
            assert_eq!(value, 64, "{new}");
        }
        // The new sections in a file, and out of range there, named by their new names.
        let config = parse(&format!("{MINIMAL}[policy]\nhidden = 48\n[replay]\nbatch_size = 32\nbuffer_size = 5000\n"), &[]).unwrap();
        assert_eq!((config.policy.hidden, config.replay.batch_size, config.replay.buffer_size), (48, 32, 5000));
        assert_eq!(parse(&config.to_toml(), &[]).unwrap(), config);
        for (set, field) in [("policy.hidden=0", "policy.hidden"), ("replay.batch_size=0", "replay.batch_size"), ("replay.buffer_size=0", "replay.buffer_size")] {
            let err = chain(parse(MINIMAL, &[set]).unwrap_err());
            assert!(err.contains(&format!("field `{field}`")) && err.contains("found 0"), "{err}");
        }
    }

    #[test]
    fn the_moved_fields_keep_their_defaults() {
        let config = parse(MINIMAL, &[]).unwrap();
        assert_eq!((config.policy.hidden, config.replay.batch_size, config.replay.buffer_size), (256, 100, 100_000));
        assert_eq!(config.replay.buffer_chunks(4), 25_000);
        // A config that writes the old defaults out under the old names, renamed, is the
        // default config: nothing else changed.
        let mut old: toml::Table = format!("{MINIMAL}[td3]\nhidden = 256\nbatch_size = 100\nbuffer_size = 100000\n").parse().unwrap();
        assert_eq!(rename_moved(&mut old), 3);
        assert!(old["td3"].as_table().unwrap().is_empty());
        assert_eq!(parse(&toml::to_string(&old).unwrap(), &[]).unwrap(), config);
        // A new key already set wins over the old one.
        let mut both: toml::Table = "[td3]\nhidden = 32\n[policy]\nhidden = 64\n".parse().unwrap();
        rename_moved(&mut both);
        assert_eq!(both["policy"]["hidden"].as_integer(), Some(64));
    }
}
