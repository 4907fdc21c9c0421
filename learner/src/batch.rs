//! Batches that flow from the replay buffer (`replay`) into the pure updates.
//!
//! Plain row-major `f32` buffers with their shapes, so that the replay buffer can fill them
//! without allocating and the updates can turn them into tensors in one copy.

/// Whole action chunks with their effect, for representation learning (stage 1 of ACR and the
/// periodic update). Only chunks that ran their full `k` steps are used here, since `s_{t+k}`
/// must exist.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChunkBatch {
    /// Number of chunks in the batch.
    pub n: usize,
    /// Chunk length.
    pub k: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `s_t`, the state the chunk started from. `[n, obs_dim]`
    pub s_t: Vec<f32>,
    /// The raw chunk `c = (a_t … a_{t+k-1})`. `[n, k, act_dim]`
    pub chunk: Vec<f32>,
    /// `R_{s_t}^c = Σ_{i<k} γ^i r_{t+i}`. `[n]`
    pub reward_sum: Vec<f32>,
    /// `s_{t+k}`, the state after the chunk. `[n, obs_dim]`
    pub s_tk: Vec<f32>,
}

/// `(chunk, i)` samples for TD3 over latent chunks (stage 2 of ACR, Eq. 5 and 6): one in-chunk
/// step `i < k_executed` of a stored chunk, with everything the critic target and the delayed
/// actor update need already reduced to per-sample numbers, so that the update itself never
/// touches the chunk's rewards.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransitionBatch {
    /// Number of samples in the batch.
    pub n: usize,
    /// Chunk length `k` of the buffer the samples come from.
    pub k: usize,
    pub obs_dim: usize,
    pub latent_dim: usize,
    /// `s_{t+i}`, the critic's state input. `[n, obs_dim]`
    pub s_i: Vec<f32>,
    /// `z`, the (standardised) latent chunk the actor chose at `s_t`. `[n, latent_dim]`
    pub z: Vec<f32>,
    /// The in-chunk step `i ∈ [0, k)`, as a float. `[n]`
    pub step: Vec<f32>,
    /// `Σ_{j=0}^{k_exec-i-1} γ^j r_{t+i+j}`: the discounted rewards from `t+i` to the end of
    /// the chunk as it was executed. `[n]`
    pub reward_sum: Vec<f32>,
    /// `s_{t+k_exec}`, the state after the chunk (the next chunk boundary). `[n, obs_dim]`
    pub s_next: Vec<f32>,
    /// The bootstrap factor `γ^{k_exec-i} · (1 − terminated)`: zero for a terminal chunk,
    /// the real remaining length for a chunk cut short by a time limit. `[n]`
    pub discount: Vec<f32>,
    /// `s_t`, the state at which the chunk was chosen, for the actor update. `[n, obs_dim]`
    pub s_t: Vec<f32>,
    /// The buffer slot each sample was drawn from (for relabelling its `z`, see
    /// `replay::ChunkReplay::relabel`). `[n]`; empty for a batch built by hand.
    pub slot: Vec<usize>,
}
