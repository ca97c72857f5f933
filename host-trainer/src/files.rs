//! The tool's own files: whole-or-nothing writes (content goes to a temporary file in the
//! destination's folder and is renamed over the destination only when complete, so a failure
//! or a kill never leaves a half-written CSV, report or blob behind), and [`FileError`], the
//! one error type that names the file and keeps the cause as its source.

use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// A file or folder of the tool's that could not be read, parsed or written.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The operating system refused.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: io::Error,
    },
    /// The JSON does not have the shape this version writes.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What serde_json said.
        #[source]
        source: serde_json::Error,
    },
    /// A model record (burn's format) could not be saved, loaded or applied.
    #[error("{path}: {message}")]
    Record {
        /// The record file.
        path: PathBuf,
        /// What burn said (its error types are not `Send`, so the text is kept).
        message: String,
    },
    /// A figure could not be drawn.
    #[error("{path}: figure not drawn: {message}")]
    Figure {
        /// The PNG.
        path: PathBuf,
        /// What the plotting library said (its errors are not `Send`).
        message: String,
    },
}

impl FileError {
    /// `Io` for `path`, as a `map_err` argument.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(io::Error) -> FileError {
        let path = path.into();
        move |source| FileError::Io { path, source }
    }

    /// `Json` for `path`, as a `map_err` argument.
    pub fn json(path: impl Into<PathBuf>) -> impl FnOnce(serde_json::Error) -> FileError {
        let path = path.into();
        move |source| FileError::Json { path, source }
    }

    /// `Record` for `path`, as a `map_err` argument.
    pub fn record<E: std::fmt::Display>(path: impl Into<PathBuf>) -> impl FnOnce(E) -> FileError {
        let path = path.into();
        move |e| FileError::Record {
            path,
            message: e.to_string(),
        }
    }
}

/// FNV-1a, 64 bits: a hash stable across Rust versions and platforms (unlike `std`'s), for
/// names and fingerprints that outlive a build.
pub fn fnv1a(hash: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(hash, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    })
}

/// FNV-1a's offset basis: the hash of nothing.
pub const FNV_START: u64 = 0xcbf2_9ce4_8422_2325;

/// The FNV-1a hash of a file's bytes (streamed, bounded memory).
pub fn hash_file(path: &Path) -> Result<u64, FileError> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(FileError::io(path))?;
    let mut buf = vec![0u8; 1 << 20];
    let mut h = FNV_START;
    loop {
        let n = f.read(&mut buf).map_err(FileError::io(path))?;
        if n == 0 {
            return Ok(h);
        }
        h = fnv1a(h, &buf[..n]);
    }
}

/// Creates `dir` and its parents.
pub fn create_dir_all(dir: &Path) -> Result<(), FileError> {
    std::fs::create_dir_all(dir).map_err(FileError::io(dir))
}

/// Writes `bytes` to `path` atomically ([`write_atomic`]).
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    write_atomic(path, |w| w.write_all(bytes)).map_err(FileError::io(path))
}

/// The name prefix of the temporary files [`write_atomic`] writes (what a kill can leave).
pub const PARTIAL_PREFIX: &str = ".partial-";

/// Writes `path` atomically with `fill`, which streams the content into a buffered writer.
pub fn write_atomic<F>(path: &Path, fill: F) -> io::Result<()>
where
    F: FnOnce(&mut BufWriter<&mut tempfile::NamedTempFile>) -> io::Result<()>,
{
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut builder = tempfile::Builder::new();
    builder.prefix(PARTIAL_PREFIX);
    // Temporary files are private (0600) by default; the result is an ordinary file.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o644));
    }
    let mut tmp = builder.tempfile_in(dir)?;
    {
        let mut w = BufWriter::with_capacity(1 << 20, &mut tmp);
        fill(&mut w)?;
        w.flush()?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failure_leaves_neither_destination_nor_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("out.csv");
        let err = write_atomic(&dest, |w| {
            w.write_all(b"half a file")?;
            Err(io::Error::other("disk full"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);

        write_atomic(&dest, |w| w.write_all(b"whole")).unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "whole");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
