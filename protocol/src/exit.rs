//! The exit statuses every binary of the system ends with (`learner`, `actor`, `bridge`,
//! `acr-grid`, and `python -m acr_actor` by the same rule):
//!
//! | status | meaning |
//! |---|---|
//! | 0 | success, or a clean stop (SIGINT/SIGTERM) |
//! | 1 | a failed run: it started from good input and something went wrong on the way (an actor crashed past its restarts, the learner went away, the training diverged, a file could not be written) |
//! | 2 | bad input: the arguments, the config, or a file or folder named on the command line cannot be used as given; nothing was started and nothing stored was changed |
//! | 130 | a forced stop (a second Ctrl-C) |
//!
//! A binary marks an error as bad input where it finds it, by making it (or wrapping it in)
//! a [`BadInput`]; every other error is a failed run. With `anyhow`, `bail!(BadInput::new(…))`
//! or `.context(BadInput::new("bad config"))`, `.map_err(|e| BadInput::of(e).into())`, and at the end
//! `exit::status(err.downcast_ref::<BadInput>().is_some() || err.chain().any(exit::is_bad_input))`
//! (anyhow finds a context through any later ones). The [`ProtocolError`](crate::ProtocolError)s
//! of input (a bad run id or value, a taken actor id) count as bad input wherever they occur.

use std::fmt;

/// Exit status of a failed run.
pub const FAILED: u8 = 1;
/// Exit status of bad input.
pub const BAD_INPUT: u8 = 2;
/// Exit status of a forced stop (128 + SIGINT).
pub const FORCED: u8 = 130;

/// An error (or the context of one) that the user's input caused: exit status 2. Its text is
/// the message, printed as any other error's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadInput(String);

impl BadInput {
    pub fn new(message: impl Into<String>) -> Self {
        Self(message.into())
    }

    /// An error found to be the input's fault, its whole message kept (`{:#}`: an `anyhow`
    /// error's chain of causes, `a: b: c`).
    pub fn of(error: impl fmt::Display) -> Self {
        Self(format!("{error:#}"))
    }
}

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// The exit status of an error: [`BAD_INPUT`] if it is (or is within) a [`BadInput`],
/// [`FAILED`] otherwise.
pub fn status(bad_input: bool) -> u8 {
    if bad_input { BAD_INPUT } else { FAILED }
}

/// Whether one error (not its sources) is bad input: a [`BadInput`], or a
/// [`ProtocolError`](crate::ProtocolError) that [is](crate::ProtocolError::is_bad_input).
pub fn is_bad_input(error: &(dyn std::error::Error + 'static)) -> bool {
    error.is::<BadInput>() || error.downcast_ref::<crate::ProtocolError>().is_some_and(|e| e.is_bad_input())
}

/// Whether any error of a `source()` chain is bad input ([`is_bad_input`]). With `anyhow`,
/// `err.downcast_ref::<BadInput>().is_some() || err.chain().any(exit::is_bad_input)` also
/// finds a [`BadInput`] given as a context.
pub fn in_chain(error: &(dyn std::error::Error + 'static)) -> bool {
    let mut next = Some(error);
    while let Some(e) = next {
        if is_bad_input(e) {
            return true;
        }
        next = e.source();
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct Outer(BadInput);
    impl fmt::Display for Outer {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("outer")
        }
    }
    impl std::error::Error for Outer {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn bad_input_is_found_anywhere_in_a_chain_and_nothing_else_is() {
        let bad = BadInput::new("no such folder");
        assert_eq!(bad.to_string(), "no such folder");
        assert!(in_chain(&bad));
        assert!(in_chain(&Outer(bad)));
        let io = std::io::Error::other("disk full");
        assert!(!in_chain(&io));
        assert!(in_chain(&crate::ProtocolError::ActorIdTaken { actor_id: 0, run_id: "r".into() }));
        let gone = crate::ProtocolError::LearnerGone {
            run_id: "r".into(),
            node: "n".into(),
            waited: std::time::Duration::ZERO,
            grace: std::time::Duration::ZERO,
        };
        assert!(!in_chain(&gone));
        assert_eq!(status(true), 2);
        assert_eq!(status(false), 1);
    }
}
