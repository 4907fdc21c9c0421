//! The chunk replay buffers: the random buffer `D_r` (stage 1 of ACR) and the policy buffer `D`
//! (stage 2), both of the same type, [`ChunkReplay`].
//!
//! A record is one executed action chunk: the states `s_t … s_{t+k_exec}`, the latent `z` the
//! policy chose at `s_t`, the raw chunk `c = (a_t … a_{t+k-1})` the decoder produced, the rewards
//! `r_t … r_{t+k_exec-1}`, the terminated/truncated flags and the version of the policy that
//! acted. Storage is flat and preallocated at the configured capacity (a ring: the oldest
//! record is overwritten); sampling fills caller-owned batches and allocates nothing once the
//! batch has reached its size.
//!
//! Three ways to sample:
//! - [`ChunkReplay::sample_transitions`]: `(chunk, i)` pairs for TD3 (Eq. 5, 6), uniform over
//!   all valid pairs `i < k_exec`, reduced to a [`TransitionBatch`];
//! - [`ChunkReplay::sample_chunks`]: whole full-length chunks for the representation, a
//!   [`ChunkBatch`] with `reward_sum = Σ_{i<k} γ^i r_{t+i}`;
//! - [`sample_mixed_chunks`]: the periodic update's mix of `βN` chunks from `D_r` and
//!   `(1−β)N` from `D` (appendix A.1).
//!
//! [`ChunkReplay::write_to`] / [`ChunkReplay::read_from`] give a versioned, checksummed file
//! (see "File format" below); writing the file atomically is the caller's job.
//!
//! # Deviations and decisions
//! - Capacity is counted in chunks, not environment steps. The paper's `D` holds `10^5`
//!   transitions; [`ReplayConfig::buffer_chunks`] converts that into
//!   `ceil(10^5 / k)` chunk slots, which is the same number of env steps when chunks run
//!   their full length.
//! - A chunk cut short by the episode's end stores its real length `k_exec < k`; its raw chunk
//!   `c` is still the full `[k, act_dim]` the decoder produced (the actions not executed are
//!   kept, not zeroed), and the unused state and reward slots are zero. Such a chunk must be
//!   terminated or truncated, or the push is refused.
//! - `(chunk, i)` sampling is uniform over valid pairs, so a chunk contributes in proportion to
//!   its executed length: draw a slot and an `i < k` uniformly, retry when `i ≥ k_exec`
//!   (acceptance is at least `1/k`).
//! - Representation batches use only chunks with `k_exec = k`, since `s_{t+k}` must exist; a
//!   draw rejects the others.
//! - The β-mix takes `round(β N)` chunks from `D_r` and the rest from `D`.
//! - When both flags are set, `terminated` wins (no bootstrap), as in Gymnasium.
//!
//! # File format (version 2)
//! A [`crate::frame`] of kind [`REPLAY_KIND`] (magic `ACRCHUNK`) whose sections are those of
//! [`ChunkReplay::write_sections`], which a checkpoint holds too: a structured header
//! (`k`, `obs_dim`, `act_dim`, `latent_dim`, `capacity`, `len`), then one array per column,
//! `len` records oldest first: states `[len, k+1, obs_dim]`, `z [len, latent_dim]`, chunks
//! `[len, k, act_dim]`, rewards `[len, k]` (`f32`), `k_exec` (`u32`), flags (`u8`: 1
//! terminated, 2 truncated), policy versions (`u64`). Version 1 (records interleaved, FNV-1a)
//! is refused by its version.

use std::io::{BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};

use rand::Rng;

use serde::{Deserialize, Serialize};

use crate::batch::{ChunkBatch, TransitionBatch};
use crate::checks::{RangeError, check_range};
use crate::frame::{FrameError, FrameReader, FrameWriter, Kind};

/// `[replay]`: the policy buffer `D` and the batches every algorithm's update samples from it
/// (the paper's sizes). Until issue 34 these were `td3.batch_size` and `td3.buffer_size`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// Samples per update `N` (the paper: 100). 1..=2^20.
    pub batch_size: usize,
    /// Capacity of the policy buffer `D` in environment steps (the paper: 10^5). 1..=2^31.
    pub buffer_size: usize,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self { batch_size: 100, buffer_size: 100_000 }
    }
}

impl ReplayConfig {
    /// Checks every field's range; errors name the field as `replay.<field>`.
    pub fn validate(&self) -> Result<(), RangeError> {
        check_range("replay.batch_size", self.batch_size, 1..=1 << 20)?;
        check_range("replay.buffer_size", self.buffer_size, 1..=1 << 31)?;
        Ok(())
    }

    /// Chunk slots of `D` for chunk length `k`: `ceil(buffer_size / k)`, the same number of
    /// environment steps when chunks run their full length.
    pub fn buffer_chunks(&self, k: usize) -> usize {
        self.buffer_size.div_ceil(k.max(1))
    }
}

/// The sizes every record of a buffer shares.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReplayDims {
    /// Chunk length `k` (1 for plain TD3 on raw actions).
    pub k: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Size of the policy's output `z` (`act_dim` for the identity representation).
    pub latent_dim: usize,
}

impl ReplayDims {
    /// Bytes a buffer of `capacity` records allocates (every column of [`ChunkReplay::new`]),
    /// in `u128` so that no configured size overflows it.
    pub fn bytes(&self, capacity: usize) -> u128 {
        let Self { k, obs_dim, act_dim, latent_dim } = *self;
        let floats = (k + 1) * obs_dim + latent_dim + k * act_dim + k + latent_dim;
        // f32 columns, then k_executed (u32), flags (u8), policy_version and latent_version (u64).
        let per_record = 4 * floats as u128 + 4 + 1 + 8 + 8;
        per_record * capacity as u128
    }
}

/// The current encoder as [`ChunkReplay::relabel`] calls it: `(states [m, obs_dim], chunks
/// [m, k, act_dim], next_states [m, obs_dim], m) → latents [m, latent_dim]`, each chunk with
/// the state `s_t` it started from and the state it ended in
/// ([`crate::repr::Representation::encode_transitions`]).
pub type Encoder<'a, E> = dyn FnMut(&[f32], &[f32], &[f32], usize) -> Result<Vec<f32>, E> + 'a;

/// One executed chunk, borrowed: what an actor sends and what [`ChunkReplay::push`] copies in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkRecord<'a> {
    /// `s_t … s_{t+k_exec}`. `[k_exec + 1, obs_dim]`
    pub states: &'a [f32],
    /// The standardised latent the policy chose at `s_t`. `[latent_dim]`
    pub z: &'a [f32],
    /// The raw chunk `c = D(μ + σ z)`, all `k` actions. `[k, act_dim]`
    pub chunk: &'a [f32],
    /// `r_t … r_{t+k_exec-1}`; its length is `k_exec`. `[k_exec]`
    pub rewards: &'a [f32],
    /// The episode ended in a terminal state inside this chunk: no bootstrap.
    pub terminated: bool,
    /// The episode hit its time limit inside this chunk: bootstrap from the last state.
    pub truncated: bool,
    /// Version of the weights snapshot the actor acted with.
    pub policy_version: u64,
}

impl ChunkRecord<'_> {
    /// `k_exec`, the number of steps that ran.
    pub fn k_executed(&self) -> usize {
        self.rewards.len()
    }
}

/// Errors of the replay buffer: bad records, impossible samples, damaged files.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(
        "replay buffer dims: expected k, obs_dim, act_dim, latent_dim and capacity ≥ 1, found {dims:?} with capacity {capacity}"
    )]
    InvalidDims { dims: ReplayDims, capacity: usize },
    #[error("chunk record field `{field}`: expected {expected}, found {found}")]
    Record {
        field: &'static str,
        expected: String,
        found: String,
    },
    #[error("replay buffer sampling: expected {expected}, found {found}")]
    CannotSample { expected: String, found: String },
    #[error("replay buffers of the β-mix: expected the same dims, found D_r {d_r:?} and D {d:?}")]
    MixDims { d_r: ReplayDims, d: ReplayDims },
    /// The bytes are not a readable replay buffer frame (names what was wrong).
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error("replay buffer: {what}: expected {expected}, found {found}")]
    Corrupt {
        what: &'static str,
        expected: String,
        found: String,
    },
    #[error("replay buffer file: expected dims {expected:?}, found {found:?}")]
    DimsMismatch {
        expected: ReplayDims,
        found: ReplayDims,
    },
    #[error("replay buffer file io: {0}")]
    Io(#[from] std::io::Error),
    #[error("replay buffer file `{path}`: {source}")]
    File {
        path: PathBuf,
        #[source]
        source: Box<ReplayError>,
    },
}

/// The replay buffer file's frame ([`crate::frame`]). 2: the frame and column sections (1 had
/// interleaved records and FNV-1a checksums).
pub const REPLAY_KIND: Kind = Kind {
    magic: *b"ACRCHUNK",
    version: 2,
    name: "a chunk replay buffer file",
    old_version_hint: " (it was written by an older build)",
};
/// Refuse headers that claim more than this many bytes of storage (a damaged file must not make
/// us allocate terabytes before its checksum is read).
const MAX_STORAGE_BYTES: u128 = 1 << 40;
const FLAG_TERMINATED: u8 = 1;
const FLAG_TRUNCATED: u8 = 2;

/// A ring buffer of chunk records in flat preallocated storage.
#[derive(Clone)]
pub struct ChunkReplay {
    dims: ReplayDims,
    capacity: usize,
    /// Number of stored records (≤ capacity).
    len: usize,
    /// Slot the next push writes.
    head: usize,
    /// Stored records with `k_exec = k`.
    n_full: usize,
    /// `Σ k_exec` over stored records: the number of `(chunk, i)` samples.
    n_transitions: usize,
    states: Vec<f32>,         // [capacity, k+1, obs_dim]
    z: Vec<f32>,              // [capacity, latent_dim]
    chunk: Vec<f32>,          // [capacity, k, act_dim]
    rewards: Vec<f32>,        // [capacity, k]
    k_executed: Vec<u32>,     // [capacity]
    flags: Vec<u8>,           // [capacity]
    policy_version: Vec<u64>, // [capacity]
    /// The raw latent `c̄ = E(c)` of each slot's chunk as [`ChunkReplay::relabel`] last
    /// computed it, and the representation version it was computed under (0: none yet). Not
    /// part of the file format: it is recomputed on demand.
    latent_cache: Vec<f32>,   // [capacity, latent_dim]
    latent_version: Vec<u64>, // [capacity]
}

impl std::fmt::Debug for ChunkReplay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChunkReplay")
            .field("dims", &self.dims)
            .field("capacity", &self.capacity)
            .field("len", &self.len)
            .field("n_full", &self.n_full)
            .finish_non_exhaustive()
    }
}

impl ChunkReplay {
    /// An empty buffer with all storage for `capacity` chunks allocated now.
    pub fn new(dims: ReplayDims, capacity: usize) -> Result<Self, ReplayError> {
        let ReplayDims {
            k,
            obs_dim,
            act_dim,
            latent_dim,
        } = dims;
        if k == 0 || obs_dim == 0 || act_dim == 0 || latent_dim == 0 || capacity == 0 {
            return Err(ReplayError::InvalidDims { dims, capacity });
        }
        Ok(Self {
            dims,
            capacity,
            len: 0,
            head: 0,
            n_full: 0,
            n_transitions: 0,
            states: vec![0.0; capacity * (k + 1) * obs_dim],
            z: vec![0.0; capacity * latent_dim],
            chunk: vec![0.0; capacity * k * act_dim],
            rewards: vec![0.0; capacity * k],
            k_executed: vec![0; capacity],
            flags: vec![0; capacity],
            policy_version: vec![0; capacity],
            latent_cache: vec![0.0; capacity * latent_dim],
            latent_version: vec![0; capacity],
        })
    }

    pub fn dims(&self) -> ReplayDims {
        self.dims
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Number of stored chunks.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Stored chunks that ran their full `k` steps (usable for representation batches).
    pub fn n_full_chunks(&self) -> usize {
        self.n_full
    }

    /// Stored `(chunk, i)` pairs, `Σ k_exec`: the number of environment steps held.
    pub fn n_transitions(&self) -> usize {
        self.n_transitions
    }

    /// Copies one chunk in, overwriting the oldest when full. Checks every length.
    pub fn push(&mut self, record: ChunkRecord<'_>) -> Result<(), ReplayError> {
        let ReplayDims {
            k,
            obs_dim,
            act_dim,
            latent_dim,
        } = self.dims;
        let k_exec = record.rewards.len();
        if k_exec == 0 || k_exec > k {
            return Err(ReplayError::Record {
                field: "rewards",
                expected: format!("between 1 and k = {k} rewards"),
                found: format!("{k_exec}"),
            });
        }
        if k_exec < k && !record.terminated && !record.truncated {
            return Err(ReplayError::Record {
                field: "rewards",
                expected: format!(
                    "k = {k} rewards, or fewer only for a terminated or truncated chunk"
                ),
                found: format!("{k_exec} rewards and neither flag set"),
            });
        }
        check_len(
            "states",
            record.states.len(),
            (k_exec + 1) * obs_dim,
            || format!("(k_exec + 1) × obs_dim = {} × {obs_dim}", k_exec + 1),
        )?;
        check_len("z", record.z.len(), latent_dim, || "latent_dim".to_string())?;
        check_len("chunk", record.chunk.len(), k * act_dim, || {
            format!("k × act_dim = {k} × {act_dim}")
        })?;

        let slot = self.head;
        if self.len == self.capacity {
            // Overwriting the oldest record: forget its counts.
            let old = self.k_executed[slot] as usize;
            self.n_transitions -= old;
            if old == k {
                self.n_full -= 1;
            }
        } else {
            self.len += 1;
        }
        self.head = (self.head + 1) % self.capacity;

        let row = (k + 1) * obs_dim;
        let states = &mut self.states[slot * row..(slot + 1) * row];
        states[..record.states.len()].copy_from_slice(record.states);
        states[record.states.len()..].fill(0.0);
        self.z[slot * latent_dim..(slot + 1) * latent_dim].copy_from_slice(record.z);
        self.chunk[slot * k * act_dim..(slot + 1) * k * act_dim].copy_from_slice(record.chunk);
        let rewards = &mut self.rewards[slot * k..(slot + 1) * k];
        rewards[..k_exec].copy_from_slice(record.rewards);
        rewards[k_exec..].fill(0.0);
        self.k_executed[slot] = k_exec as u32;
        self.flags[slot] =
            (record.terminated as u8 * FLAG_TERMINATED) | (record.truncated as u8 * FLAG_TRUNCATED);
        self.policy_version[slot] = record.policy_version;
        self.latent_version[slot] = 0;

        self.n_transitions += k_exec;
        if k_exec == k {
            self.n_full += 1;
        }
        Ok(())
    }

    /// The stored standardised latents of every occupied slot, `[len, latent_dim]` in slot
    /// order (not age order), for re-expressing them when the range moves
    /// ([`crate::repr::LatentRange::rebase_from`]).
    pub fn stored_z_mut(&mut self) -> &mut [f32] {
        let n = self.len * self.dims.latent_dim;
        &mut self.z[..n]
    }

    /// The `idx`-th stored record, oldest first (`idx < len`).
    pub fn record(&self, idx: usize) -> Option<ChunkRecord<'_>> {
        if idx >= self.len {
            return None;
        }
        let slot = (self.oldest_slot() + idx) % self.capacity;
        Some(self.slot_record(slot))
    }

    fn oldest_slot(&self) -> usize {
        if self.len < self.capacity {
            0
        } else {
            self.head
        }
    }

    fn slot_record(&self, slot: usize) -> ChunkRecord<'_> {
        let ReplayDims {
            k,
            obs_dim,
            act_dim,
            latent_dim,
        } = self.dims;
        let k_exec = self.k_executed[slot] as usize;
        let row = (k + 1) * obs_dim;
        ChunkRecord {
            states: &self.states[slot * row..slot * row + (k_exec + 1) * obs_dim],
            z: &self.z[slot * latent_dim..(slot + 1) * latent_dim],
            chunk: &self.chunk[slot * k * act_dim..(slot + 1) * k * act_dim],
            rewards: &self.rewards[slot * k..slot * k + k_exec],
            terminated: self.flags[slot] & FLAG_TERMINATED != 0,
            truncated: self.flags[slot] & FLAG_TRUNCATED != 0,
            policy_version: self.policy_version[slot],
        }
    }

    /// Fills `out` with `n` `(chunk, i)` samples drawn uniformly over all stored pairs
    /// `i < k_exec`, already reduced for the critic target of Eq. 5:
    /// `reward_sum = Σ_{j<k_exec−i} γ^j r_{t+i+j}`, `discount = γ^{k_exec−i}·(1 − terminated)`.
    pub fn sample_transitions<R: Rng + ?Sized>(
        &self,
        n: usize,
        gamma: f32,
        rng: &mut R,
        out: &mut TransitionBatch,
    ) -> Result<(), ReplayError> {
        if self.len == 0 {
            return Err(ReplayError::CannotSample {
                expected: "at least one stored chunk".to_string(),
                found: "an empty buffer".to_string(),
            });
        }
        let ReplayDims {
            k,
            obs_dim,
            latent_dim,
            ..
        } = self.dims;
        out.n = n;
        out.k = k;
        out.obs_dim = obs_dim;
        out.latent_dim = latent_dim;
        out.s_i.resize(n * obs_dim, 0.0);
        out.z.resize(n * latent_dim, 0.0);
        out.step.resize(n, 0.0);
        out.reward_sum.resize(n, 0.0);
        out.s_next.resize(n * obs_dim, 0.0);
        out.discount.resize(n, 0.0);
        out.s_t.resize(n * obs_dim, 0.0);
        out.slot.resize(n, 0);

        let row = (k + 1) * obs_dim;
        for b in 0..n {
            let (slot, i) = loop {
                let slot = rng.random_range(0..self.len);
                let i = rng.random_range(0..k);
                if i < self.k_executed[slot] as usize {
                    break (slot, i);
                }
            };
            let k_exec = self.k_executed[slot] as usize;
            let states = &self.states[slot * row..(slot + 1) * row];
            let rewards = &self.rewards[slot * k..slot * k + k_exec];
            // Eq. 5 with r indexed from t+i: Σ_{j=0}^{k_exec-i-1} γ^j r_{t+i+j}.
            let mut sum = 0.0f32;
            let mut g = 1.0f32;
            for &r in &rewards[i..] {
                sum += g * r;
                g *= gamma;
            }
            // After the loop g = γ^{k_exec - i}.
            let terminated = self.flags[slot] & FLAG_TERMINATED != 0;
            out.reward_sum[b] = sum;
            out.discount[b] = if terminated { 0.0 } else { g };
            out.step[b] = i as f32;
            out.slot[b] = slot;
            out.s_i[b * obs_dim..(b + 1) * obs_dim]
                .copy_from_slice(&states[i * obs_dim..(i + 1) * obs_dim]);
            out.s_next[b * obs_dim..(b + 1) * obs_dim]
                .copy_from_slice(&states[k_exec * obs_dim..(k_exec + 1) * obs_dim]);
            out.s_t[b * obs_dim..(b + 1) * obs_dim].copy_from_slice(&states[..obs_dim]);
            out.z[b * latent_dim..(b + 1) * latent_dim]
                .copy_from_slice(&self.z[slot * latent_dim..(slot + 1) * latent_dim]);
        }
        Ok(())
    }

    /// Replaces each sample's stored `z` in `batch` (drawn from this buffer by
    /// [`ChunkReplay::sample_transitions`]) with the raw latent `c̄ = E(c)` of its stored chunk
    /// under the current representation (HyAR's representation-shift correction): the caller
    /// then standardises it with the current range ([`crate::repr::LatentRange::standardise`]).
    ///
    /// `encode(states [m, obs_dim], chunks [m, k, act_dim], next_states [m, obs_dim], m) → [m,
    /// latent_dim]` is the current encoder, given each chunk's stored `s_t` and last state; `version`
    /// names the representation it belongs to (≥ 1, raised at every change). A slot's encoding
    /// is cached with its version and recomputed when it is more than `max_age` versions old
    /// (`max_age = 0`: always the current one), so each distinct stale chunk of the batch is
    /// encoded once, all in one call. Returns the number of chunks encoded.
    pub fn relabel<E>(
        &mut self,
        batch: &mut TransitionBatch,
        version: u64,
        max_age: u64,
        encode: &mut Encoder<'_, E>,
    ) -> Result<usize, E> {
        let ReplayDims { k, obs_dim, act_dim, latent_dim } = self.dims;
        assert_eq!(batch.slot.len(), batch.n, "relabel needs a batch drawn by sample_transitions");
        assert_eq!(batch.latent_dim, latent_dim, "relabel: the batch is of another buffer");
        let stale = |v: u64| v == 0 || version.saturating_sub(v) > max_age;
        // The distinct stale slots of the batch, in order of first appearance.
        let mut todo: Vec<usize> = Vec::new();
        for &slot in &batch.slot {
            if stale(self.latent_version[slot]) {
                self.latent_version[slot] = 0;
                if !todo.contains(&slot) {
                    todo.push(slot);
                }
            }
        }
        if !todo.is_empty() {
            let chunk_len = k * act_dim;
            let states_row = (k + 1) * obs_dim;
            let mut chunks = Vec::with_capacity(todo.len() * chunk_len);
            let mut states = Vec::with_capacity(todo.len() * obs_dim);
            let mut next_states = Vec::with_capacity(todo.len() * obs_dim);
            for &slot in &todo {
                chunks.extend_from_slice(&self.chunk[slot * chunk_len..(slot + 1) * chunk_len]);
                let row = slot * states_row;
                states.extend_from_slice(&self.states[row..row + obs_dim]);
                let last = row + self.k_executed[slot] as usize * obs_dim;
                next_states.extend_from_slice(&self.states[last..last + obs_dim]);
            }
            let latents = encode(&states, &chunks, &next_states, todo.len())?;
            assert_eq!(latents.len(), todo.len() * latent_dim, "relabel: the encoder returned the wrong shape");
            for (&slot, latent) in todo.iter().zip(latents.chunks_exact(latent_dim)) {
                self.latent_cache[slot * latent_dim..(slot + 1) * latent_dim].copy_from_slice(latent);
                self.latent_version[slot] = version;
            }
        }
        for (b, &slot) in batch.slot.iter().enumerate() {
            batch.z[b * latent_dim..(b + 1) * latent_dim]
                .copy_from_slice(&self.latent_cache[slot * latent_dim..(slot + 1) * latent_dim]);
        }
        Ok(todo.len())
    }

    /// Fills `out` with `n` whole full-length chunks drawn uniformly among those with
    /// `k_exec = k`, with `reward_sum = Σ_{i<k} γ^i r_{t+i}` (the reward model's target).
    pub fn sample_chunks<R: Rng + ?Sized>(
        &self,
        n: usize,
        gamma: f32,
        rng: &mut R,
        out: &mut ChunkBatch,
    ) -> Result<(), ReplayError> {
        prepare_chunk_batch(out, n, self.dims);
        self.fill_chunk_rows(0, n, gamma, rng, out)
    }

    /// Writes rows `start .. start + n` of an already sized `out`.
    fn fill_chunk_rows<R: Rng + ?Sized>(
        &self,
        start: usize,
        n: usize,
        gamma: f32,
        rng: &mut R,
        out: &mut ChunkBatch,
    ) -> Result<(), ReplayError> {
        if n == 0 {
            return Ok(());
        }
        let ReplayDims {
            k,
            obs_dim,
            act_dim,
            ..
        } = self.dims;
        if self.n_full == 0 {
            return Err(ReplayError::CannotSample {
                expected: format!("at least one chunk that ran its full k = {k} steps"),
                found: format!("none among {} stored chunks", self.len),
            });
        }
        let row = (k + 1) * obs_dim;
        for b in start..start + n {
            let slot = loop {
                let slot = rng.random_range(0..self.len);
                if self.k_executed[slot] as usize == k {
                    break slot;
                }
            };
            let states = &self.states[slot * row..(slot + 1) * row];
            out.s_t[b * obs_dim..(b + 1) * obs_dim].copy_from_slice(&states[..obs_dim]);
            out.s_tk[b * obs_dim..(b + 1) * obs_dim]
                .copy_from_slice(&states[k * obs_dim..(k + 1) * obs_dim]);
            out.chunk[b * k * act_dim..(b + 1) * k * act_dim]
                .copy_from_slice(&self.chunk[slot * k * act_dim..(slot + 1) * k * act_dim]);
            let mut sum = 0.0f32;
            let mut g = 1.0f32;
            for &r in &self.rewards[slot * k..(slot + 1) * k] {
                sum += g * r;
                g *= gamma;
            }
            out.reward_sum[b] = sum;
        }
        Ok(())
    }

    /// Writes the buffer in the versioned format of the module docs. The caller makes it
    /// atomic (write to a temporary file, then rename).
    pub fn write_to<W: Write>(&self, writer: W) -> Result<(), ReplayError> {
        let mut w = FrameWriter::new(BufWriter::with_capacity(1 << 20, writer), &REPLAY_KIND)?;
        self.write_sections(&mut w)?;
        w.finish()?;
        Ok(())
    }

    /// The buffer's sections (see "File format" in the module docs), into a frame of any kind:
    /// a replay buffer file's or a checkpoint's. Streams from the buffer's own storage.
    pub fn write_sections<W: Write>(&self, w: &mut FrameWriter<W>) -> std::io::Result<()> {
        let ReplayDims { k, obs_dim, act_dim, latent_dim } = self.dims;
        w.structured(&ReplayHead { k, obs_dim, act_dim, latent_dim, capacity: self.capacity, len: self.len })?;
        // Slots oldest first: one run, or two when the ring has wrapped.
        let oldest = self.oldest_slot();
        let first = (oldest + self.len).min(self.capacity) - oldest;
        let second = self.len - first;
        fn runs<T>(column: &[T], width: usize, oldest: usize, first: usize, second: usize) -> [&[T]; 2] {
            [&column[oldest * width..(oldest + first) * width], &column[..second * width]]
        }
        let row = (k + 1) * obs_dim;
        w.f32s(&runs(&self.states, row, oldest, first, second))?;
        w.f32s(&runs(&self.z, latent_dim, oldest, first, second))?;
        w.f32s(&runs(&self.chunk, k * act_dim, oldest, first, second))?;
        w.f32s(&runs(&self.rewards, k, oldest, first, second))?;
        w.u32s(&runs(&self.k_executed, 1, oldest, first, second))?;
        w.u8s(&runs(&self.flags, 1, oldest, first, second))?;
        w.u64s(&runs(&self.policy_version, 1, oldest, first, second))
    }

    /// Reads a buffer written by [`ChunkReplay::write_to`]; any damage (magic, version,
    /// length, checksum, impossible sizes or records) is an error, never a partial buffer.
    pub fn read_from<R: Read + Seek>(reader: R) -> Result<Self, ReplayError> {
        let mut r = FrameReader::open(reader, &REPLAY_KIND, "replay buffer")?;
        let buf = Self::read_sections(&mut r, "buffer")?;
        r.finish()?;
        Ok(buf)
    }

    /// Reads the sections of [`ChunkReplay::write_sections`] from a checked frame; `name`
    /// (`D_r`, `D`) prefixes the sections' names in errors.
    pub fn read_sections<R: Read + Seek>(r: &mut FrameReader<R>, name: &str) -> Result<Self, ReplayError> {
        let head: ReplayHead = r.structured(&format!("{name} header"))?;
        let ReplayHead { k, obs_dim, act_dim, latent_dim, capacity, len } = head;
        let row_floats = (k as u128 + 1) * obs_dim as u128 + latent_dim as u128 + k as u128 * act_dim as u128 + k as u128;
        let storage = capacity as u128 * (row_floats * 4 + 13);
        if storage > MAX_STORAGE_BYTES || len > capacity {
            return Err(ReplayError::Corrupt {
                what: "header sizes",
                expected: format!("len ≤ capacity and at most {MAX_STORAGE_BYTES} bytes of storage"),
                found: format!("{name}: len {len}, capacity {capacity}, {storage} bytes"),
            });
        }
        let dims = ReplayDims { k, obs_dim, act_dim, latent_dim };
        let mut buf = Self::new(dims, capacity)?;
        r.f32s_into(&format!("{name} states"), &mut buf.states[..len * (k + 1) * obs_dim])?;
        r.f32s_into(&format!("{name} z"), &mut buf.z[..len * latent_dim])?;
        r.f32s_into(&format!("{name} chunks"), &mut buf.chunk[..len * k * act_dim])?;
        r.f32s_into(&format!("{name} rewards"), &mut buf.rewards[..len * k])?;
        r.u32s_into(&format!("{name} k_exec"), &mut buf.k_executed[..len])?;
        r.u8s_into(&format!("{name} flags"), &mut buf.flags[..len])?;
        r.u64s_into(&format!("{name} policy versions"), &mut buf.policy_version[..len])?;
        for slot in 0..len {
            let (k_exec, flags) = (buf.k_executed[slot], buf.flags[slot]);
            if k_exec == 0 || k_exec as usize > k || flags > (FLAG_TERMINATED | FLAG_TRUNCATED) {
                return Err(ReplayError::Corrupt {
                    what: "a record",
                    expected: format!("k_exec in 1..={k} and flags ≤ 3"),
                    found: format!("k_exec {k_exec}, flags {flags} in record {slot} of {name}"),
                });
            }
            buf.n_transitions += k_exec as usize;
            if k_exec as usize == k {
                buf.n_full += 1;
            }
        }
        buf.len = len;
        buf.head = len % capacity;
        Ok(buf)
    }

    /// [`ChunkReplay::read_from`], then checks that the file holds a buffer of `expected` dims.
    pub fn read_matching<R: Read + Seek>(reader: R, expected: ReplayDims) -> Result<Self, ReplayError> {
        Self::read_from(reader)?.with_dims(expected)
    }

    fn with_dims(self, expected: ReplayDims) -> Result<Self, ReplayError> {
        if self.dims != expected {
            return Err(ReplayError::DimsMismatch { expected, found: self.dims });
        }
        Ok(self)
    }

    /// Reads the file at `path`, streamed (errors name the file).
    pub fn load(path: &Path, expected: ReplayDims) -> Result<Self, ReplayError> {
        let in_file = |e: ReplayError| match e {
            // A frame error names the file already.
            ReplayError::Frame(_) => e,
            other => ReplayError::File { path: path.to_path_buf(), source: Box::new(other) },
        };
        let mut r = FrameReader::open_file(path, &REPLAY_KIND, format!("replay buffer file `{}`", path.display()))?;
        let buf = Self::read_sections(&mut r, "buffer").map_err(in_file)?;
        r.finish()?;
        buf.with_dims(expected).map_err(in_file)
    }
}

/// Fills `out` with the periodic update's mix (appendix A.1): `round(β n)` full chunks from
/// `d_r`, the rest from `d`.
pub fn sample_mixed_chunks<R: Rng + ?Sized>(
    d_r: &ChunkReplay,
    d: &ChunkReplay,
    beta: f32,
    n: usize,
    gamma: f32,
    rng: &mut R,
    out: &mut ChunkBatch,
) -> Result<(), ReplayError> {
    if d_r.dims.k != d.dims.k
        || d_r.dims.obs_dim != d.dims.obs_dim
        || d_r.dims.act_dim != d.dims.act_dim
    {
        return Err(ReplayError::MixDims {
            d_r: d_r.dims,
            d: d.dims,
        });
    }
    if !(0.0..=1.0).contains(&beta) {
        return Err(ReplayError::CannotSample {
            expected: "β in 0..=1".to_string(),
            found: format!("β = {beta}"),
        });
    }
    let n_r = ((beta as f64) * n as f64).round() as usize;
    let n_r = n_r.min(n);
    prepare_chunk_batch(out, n, d_r.dims);
    d_r.fill_chunk_rows(0, n_r, gamma, rng, out)?;
    d.fill_chunk_rows(n_r, n - n_r, gamma, rng, out)
}

/// Sizes `out` for `n` chunks; allocates only when it grows past its capacity.
fn prepare_chunk_batch(out: &mut ChunkBatch, n: usize, dims: ReplayDims) {
    out.n = n;
    out.k = dims.k;
    out.obs_dim = dims.obs_dim;
    out.act_dim = dims.act_dim;
    out.s_t.resize(n * dims.obs_dim, 0.0);
    out.chunk.resize(n * dims.k * dims.act_dim, 0.0);
    out.reward_sum.resize(n, 0.0);
    out.s_tk.resize(n * dims.obs_dim, 0.0);
}

fn check_len(
    field: &'static str,
    found: usize,
    expected: usize,
    how: impl FnOnce() -> String,
) -> Result<(), ReplayError> {
    if found == expected {
        Ok(())
    } else {
        Err(ReplayError::Record {
            field,
            expected: format!("{} = {expected} floats", how()),
            found: format!("{found}"),
        })
    }
}

/// A buffer's first section: its dims, capacity and number of records.
#[derive(Serialize, Deserialize)]
struct ReplayHead {
    k: usize,
    obs_dim: usize,
    act_dim: usize,
    latent_dim: usize,
    capacity: usize,
    len: usize,
}
