//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `girl-envs` outside the [`girl_traits::Env`] calls
/// themselves (those return [`girl_traits::Error`], which this enum wraps).
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// An error from the trait layer (bad action, non-finite observation, needs reset, ...).
    #[error(transparent)]
    Traits(#[from] girl_traits::Error),
    /// `make` was asked for an id that no registry knows.
    #[error("unknown environment id `{id}`; known ids: {}", known.join(", "))]
    UnknownEnv {
        /// The id that was asked for.
        id: String,
        /// The ids that exist (native ones always; bridge ones when the `gymnasium` feature is on).
        known: Vec<String>,
    },
    /// `suite` was asked for a suite that does not exist.
    #[error("unknown suite `{name}`; known suites: {}", known.join(", "))]
    UnknownSuite {
        /// The suite name that was asked for.
        name: String,
        /// The suites that exist.
        known: Vec<String>,
    },
    /// An id names a bridged (gymnasium) env but the crate was built without the feature.
    #[error("environment `{id}` needs the Python bridge: rebuild with `--features gymnasium` (and run scripts/setup-python.sh)")]
    FeatureDisabled {
        /// The id that was asked for.
        id: String,
    },
    /// A distractor image could not be read or decoded.
    #[error("distractor image {}: {reason}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A file or folder could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

impl From<EnvError> for girl_traits::Error {
    fn from(e: EnvError) -> Self {
        match e {
            EnvError::Traits(t) => t,
            other => girl_traits::Error::external("girl-envs", other),
        }
    }
}

/// The result type of this crate.
pub type Result<T, E = EnvError> = std::result::Result<T, E>;
