//! The divergence guard: what the trainer does when a loss, a gradient or a parameter stops
//! being finite.
//!
//! A step of the algorithm whose loss or gradient is not finite is not applied (the algorithm
//! reports it, [`crate::algo::Refusal`]); a representation update that ends with a non-finite
//! loss or range is undone (the trainer restores the state it had before); a snapshot with a
//! non-finite value is not published, and an algorithm state with a non-finite parameter is not
//! checkpointed. Each refusal is counted (`nonfinite_refused` in `metrics.jsonl`), and when one
//! part (each of the algorithm's steps by the name it reports, such as TD3's critic steps and
//! actor steps, the representation's updates, the snapshots) has been refused
//! `schedule.max_refused_in_a_row` times in a row, the run stops with [`Diverged`]: its
//! newest checkpoint is then the last good state, which `--resume` continues from.

use std::fmt;

/// What the guard counts streaks of; each part has its own.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// One kind of step of the algorithm, by the name it reports (TD3: `critic steps`, `actor
    /// steps`).
    Algorithm(&'static str),
    /// The representation's periodic updates.
    Representation,
    /// Weights snapshots about to be published.
    Snapshot,
}

impl fmt::Display for Part {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Part::Algorithm(steps) => steps,
            Part::Representation => "representation updates",
            Part::Snapshot => "weights snapshots",
        })
    }
}

/// The run stopped because one part was refused too many times in a row.
#[derive(Debug, thiserror::Error)]
#[error(
    "training diverged: {in_a_row} {part} in a row were refused for {why} (the newest at \
     update {at_update}; schedule.max_refused_in_a_row = {in_a_row}); none of them was applied \
     or published. The newest checkpoint in the run's checkpoints/ holds the last good state, \
     which `learner --resume` continues from (lower the learning rates first)"
)]
pub struct Diverged {
    pub part: Part,
    pub in_a_row: u64,
    pub why: String,
    pub at_update: u64,
}

/// Counts refusals, in total and per part in a row.
#[derive(Debug)]
pub struct DivergenceGuard {
    max_in_a_row: u64,
    /// The current streak of each part that has had a step so far.
    in_a_row: Vec<(Part, u64)>,
    refused: u64,
}

impl DivergenceGuard {
    /// `max_in_a_row ≥ 1`: the streak at which [`refused`](Self::refused) gives up.
    pub fn new(max_in_a_row: u64) -> Self {
        Self { max_in_a_row: max_in_a_row.max(1), in_a_row: Vec::new(), refused: 0 }
    }

    fn streak(&mut self, part: Part) -> &mut u64 {
        let at = match self.in_a_row.iter().position(|(p, _)| *p == part) {
            Some(at) => at,
            None => {
                self.in_a_row.push((part, 0));
                self.in_a_row.len() - 1
            }
        };
        &mut self.in_a_row[at].1
    }

    /// A step of `part` went through: its streak ends.
    pub fn accepted(&mut self, part: Part) {
        *self.streak(part) = 0;
    }

    /// A step of `part` was refused for `why`; `Err` when that makes `max_in_a_row` in a row.
    /// The first refusal of a streak is logged as a warning.
    pub fn refused(&mut self, part: Part, why: impl fmt::Display, at_update: u64) -> Result<(), Diverged> {
        self.refused += 1;
        let max_in_a_row = self.max_in_a_row;
        let streak = self.streak(part);
        *streak += 1;
        let streak = *streak;
        if streak == 1 {
            tracing::warn!(
                update = at_update,
                "divergence guard: {why}; the step was not applied (refused {part} are counted in \
                 metrics.jsonl's nonfinite_refused; {} in a row stop the run)",
                max_in_a_row
            );
        }
        if streak >= max_in_a_row {
            return Err(Diverged { part, in_a_row: streak, why: why.to_string(), at_update });
        }
        Ok(())
    }

    /// Refusals over this learner process, every part together.
    pub fn total(&self) -> u64 {
        self.refused
    }

    /// The longest current streak (any part).
    pub fn longest_streak(&self) -> u64 {
        self.in_a_row.iter().map(|&(_, n)| n).max().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_streak_of_one_part_stops_at_the_limit_and_an_accepted_step_ends_it() {
        let mut g = DivergenceGuard::new(3);
        g.refused(Part::Algorithm("critic steps"), "a non-finite critic loss", 10).unwrap();
        g.refused(Part::Algorithm("critic steps"), "a non-finite critic loss", 10).unwrap();
        g.accepted(Part::Algorithm("critic steps"));
        g.refused(Part::Algorithm("critic steps"), "a non-finite critic loss", 11).unwrap();
        // Another part's refusals do not add to the critic's streak.
        g.refused(Part::Algorithm("actor steps"), "a non-finite actor loss", 11).unwrap();
        g.refused(Part::Algorithm("actor steps"), "a non-finite actor loss", 11).unwrap();
        g.refused(Part::Algorithm("critic steps"), "a non-finite critic loss", 11).unwrap();
        assert_eq!(g.longest_streak(), 2);
        let err = g.refused(Part::Algorithm("critic steps"), "a non-finite critic gradient", 12).unwrap_err();
        assert_eq!((err.part, err.in_a_row, err.at_update), (Part::Algorithm("critic steps"), 3, 12));
        let text = err.to_string();
        assert!(
            text.contains("3 critic steps in a row were refused for a non-finite critic gradient")
                && text.contains("--resume"),
            "{text}"
        );
        assert_eq!(g.total(), 7);
    }

    #[test]
    fn a_limit_of_one_stops_at_the_first_refusal() {
        let mut g = DivergenceGuard::new(1);
        assert!(g.refused(Part::Representation, "a non-finite encoder loss", 0).is_err());
        let mut g = DivergenceGuard::new(0);
        assert!(g.refused(Part::Snapshot, "a NaN in the policy", 0).is_err());
    }
}
