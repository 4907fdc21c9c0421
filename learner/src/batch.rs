//! Batches that flow from the replay buffer ([`crate::replay`]) into the pure updates.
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
