//! `step` (and `reset`, once the env exists) allocate nothing: actors run them in a hot loop.
//! A counting global allocator counts the Rust allocations made on this test's own thread
//! (MuJoCo's C code allocates its arena once in `mj_makeData` and does not allocate per step).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use actors::envs::{self, TASK_NAMES};

struct CountingAlloc;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn allocations() -> usize {
    ALLOCATIONS.with(|n| n.get())
}

#[test]
fn step_and_reset_do_not_allocate() {
    for name in TASK_NAMES {
        let at_make = allocations();
        let mut env = envs::make(name).unwrap();
        // The counter sees allocations: building an env makes some (its buffers, its spec).
        assert!(
            allocations() > at_make,
            "{name}: the counting allocator counted nothing"
        );
        let spec = env.spec().clone();
        let actions: Vec<Vec<f32>> = (0..spec.max_episode_steps * 2)
            .map(|t| {
                spec.act_high
                    .iter()
                    .map(|&h| h * ((t as f32) * 0.7).sin())
                    .collect()
            })
            .collect();
        env.reset(Some(0));
        let before = allocations();
        let mut reward = 0.0f32;
        for action in &actions {
            let step = env.step(action).unwrap();
            reward += step.reward;
            if step.truncated {
                env.reset(None);
            }
        }
        env.reset(Some(1));
        let after = allocations();
        assert_eq!(
            after - before,
            0,
            "{name}: {} allocations in {} steps",
            after - before,
            actions.len()
        );
        assert!(reward.is_finite());
    }
}
