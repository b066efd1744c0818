//! The one bounded text reader: a table or a config is read whole, but never more than a limit,
//! so a device (`/dev/zero`) or a huge file is refused after `limit + 1` bytes instead of
//! filling memory.

use std::io::Read;
use std::path::Path;
use thiserror::Error;

/// Errors reading a text file with [`read_bounded`]. The path is the caller's to add.
#[derive(Debug, Error)]
pub enum ReadError {
    /// Opening or reading failed (the file is missing, a directory, not readable, ...).
    #[error(transparent)]
    Io(std::io::Error),
    #[error("larger than {limit} bytes: not the expected text file")]
    TooLarge { limit: u64 },
    #[error("not UTF-8 text (invalid byte at offset {offset}, line {line})")]
    NotUtf8 {
        offset: usize,
        line: usize,
        #[source]
        source: std::str::Utf8Error,
    },
}

impl ReadError {
    /// The I/O error underneath, if reading itself failed (e.g. to tell a missing file).
    pub fn io(&self) -> Option<&std::io::Error> {
        match self {
            ReadError::Io(e) => Some(e),
            _ => None,
        }
    }
}

/// For callers whose errors carry an `std::io::Error`: an I/O failure stays itself, the other
/// errors become `InvalidData` with the [`ReadError`] inside (its message, and reachable with
/// `get_ref`).
impl From<ReadError> for std::io::Error {
    fn from(e: ReadError) -> std::io::Error {
        match e {
            ReadError::Io(e) => e,
            other => std::io::Error::new(std::io::ErrorKind::InvalidData, other),
        }
    }
}

/// Reads all of `source` as UTF-8 text of at most `limit` bytes.
pub fn read_bounded(source: impl Read, limit: u64) -> Result<String, ReadError> {
    let mut buf = Vec::new();
    source
        .take(limit.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(ReadError::Io)?;
    if buf.len() as u64 > limit {
        return Err(ReadError::TooLarge { limit });
    }
    String::from_utf8(buf).map_err(|e| {
        let offset = e.utf8_error().valid_up_to();
        ReadError::NotUtf8 {
            offset,
            line: 1 + e.as_bytes()[..offset]
                .iter()
                .filter(|&&b| b == b'\n')
                .count(),
            source: e.utf8_error(),
        }
    })
}

/// Opens `path` and reads it with [`read_bounded`].
pub fn read_file_bounded(path: &Path, limit: u64) -> Result<String, ReadError> {
    let file = std::fs::File::open(path).map_err(ReadError::Io)?;
    read_bounded(file, limit)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_device_is_refused_after_the_limit() {
        let e = read_file_bounded(Path::new("/dev/zero"), 4096).unwrap_err();
        assert!(matches!(e, ReadError::TooLarge { limit: 4096 }), "{e:?}");
        assert_eq!(
            e.to_string(),
            "larger than 4096 bytes: not the expected text file"
        );
        // Exactly the limit is fine.
        assert_eq!(read_bounded(&b"abcd"[..], 4).unwrap(), "abcd");
        assert!(read_bounded(&b"abcde"[..], 4).is_err());
    }

    #[test]
    fn bad_utf8_names_offset_and_line() {
        let e = read_bounded(&b"from,to\n000,\xff01\n"[..], 100).unwrap_err();
        assert_eq!(
            e.to_string(),
            "not UTF-8 text (invalid byte at offset 12, line 2)"
        );
        assert!(std::error::Error::source(&e).is_some());
    }

    #[test]
    fn a_missing_file_keeps_its_io_error() {
        let e = read_file_bounded(Path::new("/nonexistent/softgait"), 10).unwrap_err();
        assert_eq!(
            e.io().map(std::io::Error::kind),
            Some(std::io::ErrorKind::NotFound)
        );
        let io: std::io::Error = e.into();
        assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
        let io: std::io::Error = ReadError::TooLarge { limit: 3 }.into();
        assert_eq!(io.kind(), std::io::ErrorKind::InvalidData);
        assert!(io.to_string().starts_with("larger than 3 bytes"), "{io}");
        assert!(io.get_ref().unwrap().is::<ReadError>());
    }
}
