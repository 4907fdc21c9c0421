//! SIGINT and SIGTERM as a flag, for the processes whose loops look at it between bounded
//! steps: the actor (between chunk rounds) and the Zenoh bridge (between polls).
//!
//! The handler only stores to an atomic (async-signal-safe). The actor checks the flag after
//! every round of chunks and after every bounded wait (at most 100 ms), so a signal stops it
//! within one round: every chunk already begun is finished and sent whole, none is sent
//! half-written. A second signal while the first is still being handled exits at once with
//! status 130 (`_exit`, also async-signal-safe), for a human whose process is stuck.
//!
//! The library never installs it: the binaries' `main` does (`main.rs` of `actors` and
//! `bridge`); the learner has its own signals thread (tokio's), feeding its `Shutdown`.
//!
//! # Deviations and decisions
//! - Plain `sigaction` from `libc` rather than a signal crate or tokio: neither process has an
//!   async runtime, and the flag is all they need. iceoryx2's own signal handling is disabled in
//!   the protocol's endpoints, so nothing else installs handlers for these signals.
//! - `SA_RESTART` is set so that ordinary system calls resume; `epoll_wait` is never restarted
//!   by the kernel, and the endpoint's wait absorbs the interruption.

use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_signal: libc::c_int) {
    if STOP.swap(true, Ordering::SeqCst) {
        // SAFETY: `_exit` is async-signal-safe.
        unsafe { libc::_exit(130) };
    }
}

/// Installs the handler for SIGINT and SIGTERM and returns the flag it raises.
pub fn install() -> std::io::Result<&'static AtomicBool> {
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed `sigaction` is a valid starting value; the handler only touches an
        // atomic and `_exit`, both async-signal-safe.
        let result = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut())
        };
        if result != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(&STOP)
}
