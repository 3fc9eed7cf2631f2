//! What can go wrong writing or reading a recording.

use std::fmt;
use std::path::{Path, PathBuf};

/// What can go wrong writing or reading a recording.
#[derive(Debug)]
pub enum RecordError {
    /// A file could not be created, written, renamed or read.
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done ("create", "read", ...).
        what: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    Mcap {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
    /// A message could not be encoded (its `Serialize` failed).
    Encode {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// The file is not a recording of a run: not MCAP, no `wmr.run` metadata, or a
    /// message that does not decode.
    NotARun {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The shared-memory transport failed while recording a stack.
    Ipc(String),
}

impl fmt::Display for RecordError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RecordError::Io { path, what, source } => {
                write!(f, "{}: cannot {what}: {source}", path.display())
            }
            RecordError::Mcap { path, source } => {
                // The MCAP error names what failed; the I/O error under it says why.
                match std::error::Error::source(source) {
                    Some(cause) => write!(f, "{}: {source}: {cause}", path.display()),
                    None => write!(f, "{}: {source}", path.display()),
                }
            }
            RecordError::Encode { path, source } => {
                write!(f, "{}: cannot encode a message: {source}", path.display())
            }
            RecordError::NotARun { path, reason } => {
                write!(f, "{}: not a wmr run recording: {reason}", path.display())
            }
            RecordError::Ipc(e) => write!(f, "recording the stack: {e}"),
        }
    }
}

/// The message says its cause, once; the cause is kept as the variant's field (not as
/// `source()`, which would print it a second time in a chain).
impl std::error::Error for RecordError {}

pub(super) fn finished(path: &Path) -> RecordError {
    RecordError::Io {
        path: path.to_path_buf(),
        what: "write",
        source: std::io::Error::other("the recording was already finished"),
    }
}

pub(super) fn not_a_run(path: &Path, reason: impl Into<String>) -> RecordError {
    RecordError::NotARun {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}
