//! The fast step's reused activation buffers ([`Workspace`]).

use std::collections::HashMap;

/// Reused activation buffers, pooled by length: after the first step at a shape, a step
/// allocates nothing here. A buffer comes back with the contents it was returned with; every
/// user overwrites (or explicitly clears) what it takes.
#[derive(Default)]
pub struct Workspace {
    pub(super) free: HashMap<usize, Vec<Vec<f32>>>,
}

impl Workspace {
    pub(super) fn get(&mut self, len: usize) -> Vec<f32> {
        self.free
            .get_mut(&len)
            .and_then(Vec::pop)
            .unwrap_or_else(|| vec![0.0; len])
    }

    pub(super) fn put(&mut self, v: Vec<f32>) {
        self.free.entry(v.len()).or_default().push(v);
    }
}
