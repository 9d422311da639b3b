//! The error type of the `girl` package.

use std::path::PathBuf;

/// Errors of the agent, replay, trainer and checkpoints.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// From the trait layer (shapes, NaN, bad configs).
    #[error(transparent)]
    Traits(#[from] girl_traits::Error),
    /// A tensor operation failed.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A saved file exists but is not what it should be (truncated, wrong layout, bad JSON).
    #[error("{path} is corrupt or incompatible: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A checkpoint written in a format this build does not read.
    #[error(
        "{path} is checkpoint format {found}; this build reads format {supported} (format 1 \
         stored the grounders' and the actor-critic's linear layers as [out, in]: resume such a \
         run with the build that wrote it, or start it again)"
    )]
    CheckpointFormat {
        /// The tensor file.
        path: PathBuf,
        /// Its format.
        found: u32,
        /// The format this build writes.
        supported: u32,
    },
    /// A loss became NaN or infinite: the run stops and keeps its last good checkpoint.
    #[error("{what} is {value}: training stopped; the last good checkpoint is kept")]
    NonFiniteLoss {
        /// Which loss.
        what: String,
        /// Its value.
        value: f64,
    },
    /// A configuration whose sizes cannot be allocated on this machine.
    #[error("too large: {what} needs about {need} bytes, this machine has {available} available; lower the sizes")]
    TooLarge {
        /// What was sized.
        what: String,
        /// Bytes it needs (a rough bound).
        need: u128,
        /// Bytes available.
        available: u128,
    },

    /// A device this build was compiled without.
    #[error(
        "device {device} needs the `{feature}` cargo feature: build with --features {feature}"
    )]
    DeviceUnavailable {
        /// The device asked for.
        device: String,
        /// The feature that adds it.
        feature: &'static str,
    },

    /// Another running process writes this run directory.
    #[error("{path} is held by process {pid}, which is still running: one writer per run directory (stop it, or pick another --run-dir / --shard)")]
    Locked {
        /// The lock file.
        path: PathBuf,
        /// The owner's pid.
        pid: u32,
    },
    /// From a grounder.
    #[error(transparent)]
    Grounding(#[from] girl_grounding::GroundingError),
    /// From an environment.
    #[error(transparent)]
    Envs(#[from] girl_envs::EnvError),
    /// From the world model.
    #[error(transparent)]
    Rssm(#[from] girl_rssm::Error),
    /// The replay would not fit in the memory budget.
    #[error("replay of {capacity} steps needs {need} bytes but the budget is {budget} bytes; lower the capacity to at most {fits} steps or raise the budget")]
    ReplayTooLarge {
        /// Requested capacity in steps.
        capacity: usize,
        /// Bytes the full replay needs.
        need: u64,
        /// Bytes available.
        budget: u64,
        /// The largest capacity that fits.
        fits: u64,
    },
    /// From the statistics (grid reports).
    #[error(transparent)]
    Eval(#[from] girl_eval::EvalError),
    /// The replay holds fewer steps than one sampled window needs.
    #[error("replay holds {len} steps, a window needs {need}")]
    NotEnoughData {
        /// Steps stored.
        len: usize,
        /// Steps one window needs.
        need: usize,
    },
    /// A stop was requested (SIGINT / SIGTERM once [`crate::trainer::stop_on_signals`] is
    /// installed, or [`crate::trainer::request_stop`]): the run checkpointed at the episode end
    /// and stopped; training it again resumes there.
    #[error("stopped on request at env step {env_step}, checkpointed; run the same command again to resume")]
    Interrupted {
        /// The env step of the checkpoint it stopped at.
        env_step: u64,
    },
}

impl Error {
    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// An [`Error::Corrupt`] for `path`.
    pub fn corrupt(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Corrupt {
            path: path.into(),
            reason: reason.into(),
        }
    }
}

/// The result type of the `girl` package.
pub type Result<T, E = Error> = std::result::Result<T, E>;
