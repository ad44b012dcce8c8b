//! The one error type of the environment layer, and [`shorten`], which every layer above uses
//! to quote a caller's value in a message.

use std::borrow::Cow;

use thiserror::Error;

/// Most characters of a caller's value that a message quotes.
pub const QUOTE_LIMIT: usize = 200;

/// `text` cut to [`QUOTE_LIMIT`] characters, with "..." when it was longer: how an error message
/// quotes a value it was given. A server sends the message whole (gRPC puts it in a header that
/// clients limit to a few kB), so a message must not grow with the value it complains about.
/// It lives in this crate, the lowest that quotes input, so every layer cuts the same way.
pub fn shorten(text: &str) -> Cow<'_, str> {
    match text.char_indices().nth(QUOTE_LIMIT) {
        None => Cow::Borrowed(text),
        Some((end, _)) => Cow::Owned(format!("{}...", &text[..end])),
    }
}

/// Everything that can go wrong when making, resetting or stepping an environment.
///
/// Every variant names what was wrong and what would have been accepted, so the message can be
/// shown to a user as it is (the server turns these into `INVALID_ARGUMENT` / `FAILED_PRECONDITION`).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EnvError {
    /// The id is not in the registry.
    #[error("unknown environment {:?}; available: {available}", shorten(.id))]
    UnknownEnv {
        /// The id that was asked for.
        id: String,
        /// Comma-separated registered ids.
        available: String,
    },
    /// A parameter name the environment does not have.
    #[error("{env} has no parameter {:?}; its parameters are: {allowed}", shorten(.name))]
    UnknownParameter {
        /// Environment id.
        env: String,
        /// The unknown name.
        name: String,
        /// Comma-separated parameter names.
        allowed: String,
    },
    /// A parameter value outside its allowed range or set.
    #[error(
        "{env}: parameter {} = {value} is out of range; allowed: {allowed}",
        shorten(.name)
    )]
    InvalidParameter {
        /// Environment id.
        env: String,
        /// Parameter name.
        name: String,
        /// The rejected value, as given (a string quoted, and cut by [`shorten`]).
        value: String,
        /// The allowed range or set, e.g. `[0, 20]` or `one of sparse, dense`.
        allowed: String,
    },
    /// `step` was called before the first `reset`, or after an episode ended.
    #[error("step called {when}; call reset first")]
    NeedsReset {
        /// "before reset" or "after the episode ended".
        when: &'static str,
    },
    /// An action slice of the wrong length.
    #[error("action has {got} values; the action space has {expected}")]
    ActionLength {
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
    },
    /// An action containing NaN or an infinity.
    #[error("action[{index}] is {value}, not a finite number")]
    NonFiniteAction {
        /// Index of the first offending value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A discrete action that is not one of the space's indices.
    #[error("action[{index}] is {value}, not one of the actions 0 to {last} of Discrete({n})", last = .n - 1)]
    InvalidAction {
        /// Index of the first offending value (the copy, for a vectorised step).
        index: usize,
        /// The value.
        value: f32,
        /// Number of actions.
        n: usize,
    },
    /// An explicit reset state that does not fit the environment.
    #[error("invalid reset state: {reason}")]
    InvalidState {
        /// What is wrong with it.
        reason: String,
    },
    /// A vectorised call with a copy index or count that does not fit.
    #[error("vectorised env: {reason}")]
    Vector {
        /// What is wrong.
        reason: String,
    },
}

/// Shorthand for results of this crate.
pub type Result<T, E = EnvError> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shorten_cuts_long_text_on_a_character_boundary() {
        assert_eq!(shorten("short"), "short");
        let exact = "x".repeat(QUOTE_LIMIT);
        assert_eq!(shorten(&exact), exact);
        let long = "\u{e9}".repeat(QUOTE_LIMIT + 1);
        let cut = shorten(&long);
        assert_eq!(cut.chars().count(), QUOTE_LIMIT + 3);
        assert!(cut.ends_with("\u{e9}..."), "{cut}");
    }

    #[test]
    fn messages_quote_at_most_the_limit() {
        let e = EnvError::UnknownParameter {
            env: "Pendulum-v1".into(),
            name: "n".repeat(100_000),
            allowed: "g, m, l".into(),
        };
        let message = e.to_string();
        assert!(message.len() < QUOTE_LIMIT + 100, "{}", message.len());
        assert!(message.contains("nnn...\""), "{message}");
    }
}
