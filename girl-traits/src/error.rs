//! The error type shared by the GIRL crates' traits.

/// Everything that can go wrong in the vocabulary crate and in the trait contracts.
///
/// Crates above this one wrap it with `#[from]` in their own error enums.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed inside candle.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// An input had the wrong shape.
    #[error("{what}: expected shape {expected}, got {got}")]
    Shape {
        /// What was being checked.
        what: String,
        /// The shape that was expected, in words or dims.
        expected: String,
        /// The shape that arrived.
        got: String,
    },
    /// A value that must be finite was NaN or infinite.
    #[error("{what} is not finite ({value})")]
    NonFinite {
        /// Which quantity.
        what: String,
        /// The offending value.
        value: f64,
    },
    /// A configuration or argument was rejected before any work was done.
    #[error("invalid {what}: {reason}")]
    Invalid {
        /// Which configuration field or argument.
        what: String,
        /// Why it was rejected.
        reason: String,
    },
    /// An environment was stepped before `reset`, or after its episode ended.
    #[error("environment {env}: step called without a reset (before the first reset or after the episode ended)")]
    NeedsReset {
        /// The environment id.
        env: String,
    },
    /// A task index was outside the tasks a component knows.
    #[error("task {task} is out of range: {tasks} task(s) configured")]
    TaskOutOfRange {
        /// The task index that was asked for.
        task: usize,
        /// How many tasks there are.
        tasks: usize,
    },
    /// An environment failed while stepping or resetting.
    #[error("environment {env} at step {step}: {message}")]
    Env {
        /// The environment id.
        env: String,
        /// The step count within the episode when it failed.
        step: usize,
        /// What went wrong.
        message: String,
    },
    /// An implementation broke the contract of its trait (see [`crate::testing`]).
    #[error("conformance check `{check}` failed: {message}")]
    Conformance {
        /// The name of the check.
        check: &'static str,
        /// What was observed.
        message: String,
    },
    /// An error from another crate, kept with its source.
    #[error("{context}: {source}")]
    External {
        /// Where it happened.
        context: String,
        /// The underlying error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
}

impl Error {
    /// Wraps an error from another crate, keeping it as the source.
    pub fn external(
        context: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self::External {
            context: context.into(),
            source: Box::new(source),
        }
    }

    /// An [`Error::Invalid`] for a configuration field or argument.
    pub fn invalid(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            what: what.into(),
            reason: reason.into(),
        }
    }

    /// An [`Error::Shape`] from dims.
    pub fn shape(
        what: impl Into<String>,
        expected: impl std::fmt::Debug,
        got: impl std::fmt::Debug,
    ) -> Self {
        Self::Shape {
            what: what.into(),
            expected: format!("{expected:?}"),
            got: format!("{got:?}"),
        }
    }
}

/// Fails with [`Error::NonFinite`] unless `value` is finite.
pub fn ensure_finite(what: &str, value: f64) -> Result<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(Error::NonFinite {
            what: what.to_string(),
            value,
        })
    }
}

/// The result type of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
