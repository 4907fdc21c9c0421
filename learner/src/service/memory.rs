//! The replay buffers' memory against the machine's, before anything is allocated: a
//! `replay.buffer_size` far beyond memory is refused with the figures, not found out by the
//! allocator (or, with Linux's overcommit, by the OOM killer hours into the run).

use anyhow::bail;

use crate::config::LearnerConfig;
use crate::replay::ReplayDims;

/// What the two buffers of a run allocate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReplayMemory {
    /// `D_r`: `schedule.random_chunks` chunks.
    pub d_r: u128,
    /// `D`: `replay.buffer_size` environment steps, in chunks of `k`.
    pub d: u128,
}

impl ReplayMemory {
    pub fn of(cfg: &LearnerConfig, dims: ReplayDims) -> Self {
        Self {
            d_r: dims.bytes(cfg.schedule.random_chunks as usize),
            d: dims.bytes(cfg.replay.buffer_chunks(dims.k)),
        }
    }

    pub fn total(&self) -> u128 {
        self.d_r + self.d
    }

    /// One line for `--check` and the log.
    pub fn describe(&self, available: Option<u128>) -> String {
        let avail = available.map_or("unknown".to_string(), gib);
        format!(
            "replay buffers: D_r {} + D {} = {} (available on this machine: {avail})",
            gib(self.d_r),
            gib(self.d),
            gib(self.total())
        )
    }

    /// An error naming the fields to lower when the buffers need more than `available` bytes
    /// (`None`: unknown, nothing is refused).
    pub fn check_fits(&self, cfg: &LearnerConfig, available: Option<u128>) -> anyhow::Result<()> {
        let Some(available) = available else { return Ok(()) };
        if self.total() > available {
            bail!(
                "the replay buffers need {} but this machine has {} available (MemAvailable): D (replay.buffer_size = {} steps) takes {}, D_r (schedule.random_chunks = {} chunks) {}; lower replay.buffer_size or schedule.random_chunks",
                gib(self.total()),
                gib(available),
                cfg.replay.buffer_size,
                gib(self.d),
                cfg.schedule.random_chunks,
                gib(self.d_r)
            );
        }
        Ok(())
    }
}

fn gib(bytes: u128) -> String {
    format!("{:.2} GiB", bytes as f64 / (1u64 << 30) as f64)
}

/// `MemAvailable` of `/proc/meminfo` in bytes; `None` where there is none.
pub fn available_bytes() -> Option<u128> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    parse_mem_available(&text)
}

fn parse_mem_available(meminfo: &str) -> Option<u128> {
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let mut parts = line["MemAvailable:".len()..].split_whitespace();
    let value: u128 = parts.next()?.parse().ok()?;
    match parts.next() {
        Some("kB") => Some(value * 1024),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dims() -> ReplayDims {
        ReplayDims { k: 4, obs_dim: 23, act_dim: 7, latent_dim: 14 }
    }

    fn config() -> LearnerConfig {
        LearnerConfig::from_toml("[run]\nenv = \"pusher\"\n", &[], std::path::Path::new("t.toml")).unwrap()
    }

    #[test]
    fn buffers_beyond_memory_are_refused_with_the_fields_named() {
        let mut cfg = config();
        cfg.replay.buffer_size = 100_000;
        let mem = ReplayMemory::of(&cfg, dims());
        // 25000 chunks of (5·23 + 14 + 28 + 4 + 14) f32 + 21 bytes each.
        assert_eq!(mem.d, 25_000 * (4 * 175 + 21));
        assert!(mem.check_fits(&cfg, Some(mem.total())).is_ok());
        assert!(mem.check_fits(&cfg, None).is_ok());
        cfg.replay.buffer_size = 1 << 50;
        let huge = ReplayMemory::of(&cfg, dims());
        let err = huge.check_fits(&cfg, Some(16 << 30)).unwrap_err().to_string();
        assert!(err.contains("replay.buffer_size = 1125899906842624"), "{err}");
        assert!(err.contains("16.00 GiB available"), "{err}");
    }

    #[test]
    fn mem_available_is_read_in_kib() {
        let text = "MemTotal:       16384000 kB\nMemFree:  100 kB\nMemAvailable:    8192000 kB\n";
        assert_eq!(parse_mem_available(text), Some(8_192_000 * 1024));
        assert_eq!(parse_mem_available("MemTotal: 1 kB\n"), None);
    }
}
