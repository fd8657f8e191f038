//! The crate's typed error. Every variant that concerns a file names it.

use std::path::{Path, PathBuf};

/// Everything that can go wrong in fidnet, as one enum so that applications can match on it.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The file was read but its contents are not what the format requires.
    #[error("{}: {msg}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        msg: String,
    },
    /// The scan has no point that can be projected (empty, or all points invalid).
    #[error("{}: {msg}", path.display())]
    UnusableScan {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        msg: String,
    },
    /// A weight file is missing a tensor, has an unexpected one, or a wrong shape or dtype.
    #[error("{}: {msg}", path.display())]
    Weights {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        msg: String,
    },
    /// A setting (sensor, size, flag combination) is not valid.
    #[error("invalid setting: {0}")]
    InvalidSetting(String),
    /// No GPU adapter was found, or the one found lacks what is needed.
    #[error("GPU unavailable: {0}")]
    NoAdapter(String),
    /// A wgpu call failed (device lost, validation error, out of memory, mapping failed).
    #[error("GPU error: {0}")]
    Gpu(String),
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    /// A format error on `path`.
    pub fn format(path: &Path, msg: impl Into<String>) -> Self {
        Error::Format {
            path: path.to_path_buf(),
            msg: msg.into(),
        }
    }
}
