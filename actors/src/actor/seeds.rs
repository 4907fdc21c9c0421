//! Seeds of an actor's random streams, derived from the run seed so that a run is reproducible.
//!
//! Every stream an actor uses is a ChaCha8 generator (`seed_from_u64`) whose seed is a
//! SplitMix64 chain over `(run seed S, actor id a, env index e, stream tag)`:
//! `seed = mix(mix(mix(mix(S) ^ a) ^ e) ^ tag)` with `mix` = one SplitMix64 output step.
//! Three streams per env (the contract's "(S, a, e)", its noise RNG "likewise", and
//! "(S, a, e, eval)"):
//! - [`Stream::TrainEnv`]: the first `reset` of training env `e` (later resets continue the env's
//!   own RNG, as gymnasium does).
//! - [`Stream::TrainNoise`]: env `e`'s exploration noise and its uniform random chunks.
//! - [`Stream::EvalEnv`]: the first `reset` of evaluation env `e`.
//!
//! # Deviations and decisions
//! - The tags are the ASCII bytes of `"env"`, `"noise"` and `"eval"` read as little-endian
//!   integers, so the derivation can be written down in any language.

/// One output step of SplitMix64 (Steele, Lea, Flood 2014): a bijective 64-bit mixer.
pub const fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The random streams of one env of one actor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// The training env's first reset.
    TrainEnv,
    /// The training env's exploration noise and random chunks.
    TrainNoise,
    /// The evaluation env's first reset.
    EvalEnv,
}

impl Stream {
    /// The tag mixed in last: the stream's name as little-endian ASCII.
    pub const fn tag(self) -> u64 {
        const fn ascii(name: &[u8]) -> u64 {
            let mut v = 0u64;
            let mut i = 0;
            while i < name.len() {
                v |= (name[i] as u64) << (8 * i);
                i += 1;
            }
            v
        }
        match self {
            Stream::TrainEnv => ascii(b"env"),
            Stream::TrainNoise => ascii(b"noise"),
            Stream::EvalEnv => ascii(b"eval"),
        }
    }
}

/// The run seed an actor process derives its streams from in incarnation `incarnation`: the
/// run seed itself for incarnation 0 (a run's first start), otherwise
/// `mix(mix(S) ^ mix(incarnation ^ "restart"))`, so that an actor restarted after a crash, or
/// started by a resumed learner, does not replay the trajectories of its earlier life.
pub const fn incarnation_seed(run_seed: u64, incarnation: u64) -> u64 {
    if incarnation == 0 {
        return run_seed;
    }
    // "restart" as little-endian ASCII.
    const TAG: u64 = 0x0074_7261_7473_6572;
    splitmix64(splitmix64(run_seed) ^ splitmix64(incarnation ^ TAG))
}

/// The seed of `stream` for env `env_idx` of actor `actor_id` in a run seeded `run_seed`.
pub const fn derive(run_seed: u64, actor_id: u32, env_idx: u32, stream: Stream) -> u64 {
    let h = splitmix64(run_seed);
    let h = splitmix64(h ^ actor_id as u64);
    let h = splitmix64(h ^ env_idx as u64);
    splitmix64(h ^ stream.tag())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_matches_the_reference_sequence() {
        // The reference generator's first outputs from state 0 (state advances by the golden
        // gamma before mixing): 0xe220a8397b1dcdaf, 0x6e789e6aa1b965f4.
        assert_eq!(splitmix64(0), 0xe220_a839_7b1d_cdaf);
        assert_eq!(splitmix64(0x9E37_79B9_7F4A_7C15), 0x6e78_9e6a_a1b9_65f4);
    }

    #[test]
    fn every_coordinate_changes_the_seed() {
        let base = derive(7, 1, 2, Stream::TrainEnv);
        assert_eq!(base, derive(7, 1, 2, Stream::TrainEnv));
        let others = [
            derive(8, 1, 2, Stream::TrainEnv),
            derive(7, 0, 2, Stream::TrainEnv),
            derive(7, 1, 3, Stream::TrainEnv),
            derive(7, 1, 2, Stream::TrainNoise),
            derive(7, 1, 2, Stream::EvalEnv),
            // Swapping actor and env must not collide either.
            derive(7, 2, 1, Stream::TrainEnv),
        ];
        for (i, other) in others.iter().enumerate() {
            assert_ne!(base, *other, "coordinate {i}");
        }
        assert_eq!(Stream::TrainEnv.tag(), 0x766e65);
    }

    #[test]
    fn incarnations_give_fresh_streams() {
        assert_eq!(incarnation_seed(7, 0), 7);
        let seeds = [7, incarnation_seed(7, 1), incarnation_seed(7, 2), incarnation_seed(7, 1 << 32), incarnation_seed(8, 1)];
        for i in 0..seeds.len() {
            for j in i + 1..seeds.len() {
                assert_ne!(seeds[i], seeds[j], "{i} {j}");
            }
        }
    }
}
