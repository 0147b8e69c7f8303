//! Sample files: the complete state of a simulation saved so that a run continues from it
//! bit for bit ([`state`]), and plain `x y z r` ball lists exchanged with other codes
//! ([`xyzr`]).
//!
//! Every failure is a [`SampleError`] that names the file and says what is wrong with it,
//! so a bad input is fixed from the message alone.

pub mod state;
pub mod xyzr;

use std::path::{Path, PathBuf};

pub use state::{SampleState, load, restore, save};
pub use xyzr::{read_xyzr, write_xyzr};

/// A sample file could not be written or read: the file and what is wrong with it.
#[derive(Debug)]
pub struct SampleError {
    /// The file concerned.
    pub path: PathBuf,
    /// What went wrong.
    pub kind: SampleErrorKind,
}

/// What went wrong with a sample file.
#[derive(Debug)]
pub enum SampleErrorKind {
    /// The file system refused (missing file, permissions, full disk).
    Io(std::io::Error),
    /// The file does not start with the sample-file magic bytes.
    BadMagic {
        /// The first bytes found (at most eight).
        found: Vec<u8>,
    },
    /// Another version of the binary format.
    Version {
        /// Version written in the file.
        found: u32,
    },
    /// The file is shorter than its header says.
    Truncated {
        /// Bytes present.
        have: u64,
        /// Bytes the header promises (header plus payload).
        want: u64,
    },
    /// Bytes follow the payload the header describes.
    TrailingBytes {
        /// How many.
        extra: u64,
    },
    /// The payload's checksum differs from the one in the header: the file is corrupt.
    Checksum {
        /// Checksum in the header.
        stored: u64,
        /// Checksum of the payload read.
        computed: u64,
    },
    /// The payload passed its checksum but does not decode or encode as a sample state.
    Payload(String),
    /// The state decodes but contradicts itself (e.g. a contact names a ball that is not there).
    Inconsistent(String),
    /// A line of a text ball list is wrong.
    Line {
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
}

impl SampleError {
    /// An error about `path`.
    pub fn new(path: &Path, kind: SampleErrorKind) -> Self {
        Self {
            path: path.to_path_buf(),
            kind,
        }
    }
}

impl std::fmt::Display for SampleError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: ", self.path.display())?;
        match &self.kind {
            SampleErrorKind::Io(e) => write!(f, "{e}"),
            SampleErrorKind::BadMagic { found } => write!(
                f,
                "not a csbdem sample file (wrong magic: starts with {:?}, expected {:?})",
                String::from_utf8_lossy(found),
                String::from_utf8_lossy(&state::MAGIC)
            ),
            SampleErrorKind::Version { found } => write!(
                f,
                "format version {found}, this build reads version {}",
                state::FORMAT_VERSION
            ),
            SampleErrorKind::Truncated { have, want } => write!(
                f,
                "truncated: {have} bytes, the header says the file has {want}"
            ),
            SampleErrorKind::TrailingBytes { extra } => write!(
                f,
                "{extra} unexpected bytes after the payload the header describes"
            ),
            SampleErrorKind::Checksum { stored, computed } => write!(
                f,
                "checksum mismatch (header {stored:#018x}, payload {computed:#018x}): the file is corrupt"
            ),
            SampleErrorKind::Payload(e) => write!(f, "payload does not decode: {e}"),
            SampleErrorKind::Inconsistent(e) => write!(f, "inconsistent state: {e}"),
            SampleErrorKind::Line { line, reason } => write!(f, "line {line}: {reason}"),
        }
    }
}

impl std::error::Error for SampleError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.kind {
            SampleErrorKind::Io(e) => Some(e),
            _ => None,
        }
    }
}
