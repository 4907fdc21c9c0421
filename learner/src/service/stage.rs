//! Where a run is: the stage of the training loop, as `metrics.jsonl` names it, and what the
//! actors are told in each ([`Stage::control`]): the one state the loop keeps.

use protocol::messages::Phase;

/// Where the run is: the `stage` of each `metrics.jsonl` line (`"random"`, `"pretrain"`,
/// `"policy"`, `"evaluate"`, `"resume"`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Stage 1: the actors fill `D_r` with random chunks.
    #[default]
    Random,
    /// Stage 1, continued: the representation is pre-trained on `D_r` and its range computed.
    Pretrain,
    /// Stage 2: the actors act with the latent policy; the algorithm (and the periodic update) train.
    Policy,
    /// Stage 2: an evaluation runs (the actors act without exploration noise).
    Evaluate,
    /// Not a stage the loop is in: the label of the first line of a resumed run (the state as
    /// restored from its checkpoint).
    Resume,
}

impl Stage {
    /// The name in `metrics.jsonl` and the progress line.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::Pretrain => "pretrain",
            Self::Policy => "policy",
            Self::Evaluate => "evaluate",
            Self::Resume => "resume",
        }
    }

    /// The stage of a run restored from a checkpoint taken with `stage1_done` as given.
    pub fn restored(stage1_done: bool) -> Self {
        if stage1_done { Self::Policy } else { Self::Random }
    }

    /// Whether stage 1 is over (pre-training done, weights version 1 published): what a
    /// checkpoint records as `stage1_done`.
    pub fn stage1_done(self) -> bool {
        matches!(self, Self::Policy | Self::Evaluate)
    }

    /// What the actors are told in this stage, `(phase, paused)`: random chunks while `D_r`
    /// fills, paused while the representation pre-trains; the policy with noise in stage 2,
    /// paused once `finishing` (the budget is spent); evaluation episodes unpaused, finishing
    /// or not (the final evaluation runs after the budget). `Resume` labels a line, never the
    /// loop's stage; it is told what `Policy` is.
    pub fn control(self, finishing: bool) -> (Phase, bool) {
        match self {
            Self::Random => (Phase::Random, false),
            Self::Pretrain => (Phase::Random, true),
            Self::Policy | Self::Resume => (Phase::Policy, finishing),
            Self::Evaluate => (Phase::Evaluate, false),
        }
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_stage_tells_the_actors_one_thing() {
        assert_eq!(Stage::Random.control(false), (Phase::Random, false));
        assert_eq!(Stage::Pretrain.control(false), (Phase::Random, true));
        assert_eq!(Stage::Policy.control(false), (Phase::Policy, false));
        assert_eq!(Stage::Policy.control(true), (Phase::Policy, true), "the budget is spent");
        assert_eq!(Stage::Evaluate.control(true), (Phase::Evaluate, false), "the final evaluation runs");
    }
}
