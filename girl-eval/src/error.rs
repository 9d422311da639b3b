//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `girl-eval`.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A score set with no methods at all.
    #[error("the score set has no methods")]
    NoMethods,
    /// A method with no tasks.
    #[error("method `{method}` has no tasks")]
    NoTasks {
        /// The method's name.
        method: String,
    },
    /// A task with no runs (an empty score list).
    #[error("task `{task}` has no scores (an empty list of runs)")]
    EmptyTask {
        /// The task's name.
        task: String,
    },
    /// A NaN or infinite score.
    #[error("task `{task}`, run {run}: score {value} is not a finite number")]
    NonFinite {
        /// The task's name.
        task: String,
        /// The run's index (0-based).
        run: usize,
        /// The offending value.
        value: f64,
    },
    /// Tasks of one method with different numbers of runs: rliable's score matrix is
    /// `num_runs × num_tasks`, so one method needs the same number of runs on every task
    /// (different methods may differ).
    #[error(
        "task `{task}` has {found} runs but task `{first_task}` has {expected}; \
         one method needs the same number of runs on every task (rliable's runs × tasks matrix)"
    )]
    RaggedRuns {
        /// The first task, which sets the expected run count.
        first_task: String,
        /// The number of runs of `first_task`.
        expected: usize,
        /// The task whose count differs.
        task: String,
        /// Its run count.
        found: usize,
    },
    /// A method name that is not in the score set.
    #[error("unknown method `{name}` (known: {known})")]
    UnknownMethod {
        /// The name asked for.
        name: String,
        /// The names that exist, comma separated.
        known: String,
    },
    /// Two methods compared task by task do not share the same tasks.
    #[error("the methods have different tasks: {detail}")]
    TaskMismatch {
        /// Which tasks differ.
        detail: String,
    },
    /// Paired samples of different lengths (the Wilcoxon signed-rank test pairs run i with run i).
    #[error("paired samples differ in length: {x} vs {y}")]
    LengthMismatch {
        /// Length of the first sample.
        x: usize,
        /// Length of the second sample.
        y: usize,
    },
    /// A parameter out of its range (reps = 0, confidence outside (0, 1), ...).
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// The BCa interval cannot be computed for this statistic and data.
    #[error("BCa interval not defined: {0}")]
    Bca(String),
    /// A task that the normalisation table does not know.
    #[error("task `{0}` is not in the normalisation table")]
    UnknownTask(String),
    /// An error inside a method's data, with the method named.
    #[error("method `{method}`: {source}")]
    InMethod {
        /// The method's name.
        method: String,
        /// What went wrong.
        #[source]
        source: Box<EvalError>,
    },
    /// Malformed JSON.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Drawing a plot failed.
    #[error("plot {path}: {message}")]
    Plot {
        /// The file being drawn.
        path: PathBuf,
        /// The backend's message.
        message: String,
    },
}

impl EvalError {
    /// Wraps `self` with the name of the method it happened in.
    pub fn in_method(self, method: &str) -> Self {
        EvalError::InMethod {
            method: method.to_string(),
            source: Box::new(self),
        }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        EvalError::Io {
            path: path.into(),
            source,
        }
    }
}

/// `Result` with [`EvalError`].
pub type Result<T, E = EvalError> = std::result::Result<T, E>;
