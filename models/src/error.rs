//! Errors of the models crate.

use thiserror::Error;

/// What can go wrong loading, training or running the network.
#[derive(Debug, Error)]
pub enum ModelError {
    /// A weights file that is corrupt or does not fit the network.
    #[error("unusable weights: {0}")]
    Weights(String),
    /// Metadata beside the weights that is missing, corrupt or disagrees with them.
    #[error("unusable model metadata: {0}")]
    Metadata(String),
    /// Input the network cannot take.
    #[error("invalid network input: {0}")]
    Input(String),
    /// Generating training data from the database failed.
    #[error("training data: {0}")]
    Data(#[from] hairbrush_core::CoreError),
    /// A tensor operation failed.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Result type of the models crate.
pub type Result<T, E = ModelError> = std::result::Result<T, E>;
