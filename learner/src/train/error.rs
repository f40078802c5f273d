//! Why training stops with an error: [`TrainError`], below both the training loop and the
//! run-folder writers ([`crate::metrics`]) so that each can name it without importing the other.

use std::path::PathBuf;
use std::time::Duration;

use common::wire;

/// Why training stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Run folder or file I/O.
    #[error("{what} {path}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The path involved.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// An iceoryx2 service could not be opened.
    #[error(transparent)]
    Service(#[from] wire::ServiceError),
    /// An iceoryx2 port operation failed.
    #[error(transparent)]
    Ipc(#[from] wire::IpcError),
    /// An actor process this learner launched exited.
    #[error("actor {actor} exited ({status}); see {log}")]
    ActorExited {
        /// Actor id.
        actor: usize,
        /// Exit status.
        status: String,
        /// Its log file.
        log: String,
    },
    /// A checkpoint could not be written or restored.
    #[error("checkpoint: {0}")]
    Resume(String),
    /// Shares did not arrive in time.
    #[error("update {update}: waited {waited:?} for shares from actors {missing:?}")]
    Timeout {
        /// Update number.
        update: u64,
        /// Time waited.
        waited: Duration,
        /// Actors whose share is missing.
        missing: Vec<usize>,
    },
}

/// Turns an iceoryx2 port error into [`TrainError::Ipc`], saying what was being done.
pub(super) fn ipc(what: &'static str) -> impl FnOnce(&dyn std::fmt::Debug) -> TrainError {
    move |e| wire::ipc_error(what)(e).into()
}
