//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in girl-grounding.
#[derive(Debug, thiserror::Error)]
pub enum GroundingError {
    /// An error of the shared vocabulary (shapes, invalid arguments, non-finite values).
    #[error(transparent)]
    Traits(#[from] girl_traits::Error),
    /// A tensor operation failed inside candle.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// A weights file lacks a tensor, or holds one of the wrong shape or type.
    #[error("weights file {file}: tensor `{tensor}`: {reason}")]
    Weights {
        /// The safetensors file.
        file: PathBuf,
        /// The tensor's name inside the file.
        tensor: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file (a `config.json`, a grounder config) could not be parsed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },
}

impl GroundingError {
    /// A [`GroundingError::Weights`] error.
    pub fn weights(
        file: impl Into<PathBuf>,
        tensor: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Self::Weights {
            file: file.into(),
            tensor: tensor.into(),
            reason: reason.into(),
        }
    }

    /// An invalid configuration field or argument.
    pub fn invalid(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Traits(girl_traits::Error::invalid(what, reason))
    }
}

impl From<GroundingError> for girl_traits::Error {
    fn from(e: GroundingError) -> Self {
        match e {
            GroundingError::Traits(inner) => inner,
            GroundingError::Candle(inner) => girl_traits::Error::Candle(inner),
            other => girl_traits::Error::external("girl-grounding", other),
        }
    }
}

/// The result type of this crate.
pub type Result<T, E = GroundingError> = std::result::Result<T, E>;
