//! citytile's error type. Every error is one line that names the file and the place in it, says
//! what is wrong and, where it can, what to do. The kind decides the process exit code, so
//! schedulers can tell bad input (do not retry) from a failure a re-run may get past.

use std::fmt;
use std::path::Path;

/// An error, classified by what the user (or a scheduler) should do about it.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// The input is wrong (region file, a source file): fix it, retrying will not help. Exit 2.
    Input(String),
    /// The environment failed (disk full, permissions, a killed worker): a re-run may succeed
    /// and resumes from what is complete. Exit 3.
    Resumable(String),
    /// A bug in citytile. Exit 1.
    Internal(String),
}

/// citytile's result type.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Bad input at `place` in `file` (place is e.g. `12:5` or `point 1041`), with a hint.
    pub fn input_at(file: &Path, place: impl fmt::Display, msg: impl fmt::Display) -> Error {
        let place = place.to_string();
        if place.is_empty() {
            Error::Input(format!("{}: {msg}", file.display()))
        } else {
            Error::Input(format!("{}:{place}: {msg}", file.display()))
        }
    }

    /// Bad input in `file` as a whole.
    pub fn input(file: &Path, msg: impl fmt::Display) -> Error {
        Error::input_at(file, "", msg)
    }

    /// An I/O failure while doing `what` on `path`. A missing file read as input is an
    /// input error; the rest (permissions, disk full, …) can be retried.
    pub fn io(what: Io, path: &Path, e: std::io::Error) -> Error {
        let hint = match e.kind() {
            std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded => {
                "; free space on that disk (or point [output] dir elsewhere) and run again: the \
                 build resumes, and the published version stays whole"
            }
            std::io::ErrorKind::PermissionDenied | std::io::ErrorKind::ReadOnlyFilesystem
                if !what.reads() =>
            {
                "; make the folder writable (or point [output] dir elsewhere) and run again: the \
                 published version stays whole"
            }
            _ => "",
        };
        let msg = format!("{}: cannot {}: {e}{hint}", path.display(), what.verb());
        match e.kind() {
            std::io::ErrorKind::NotFound if what.reads() => Error::Input(msg),
            _ => Error::Resumable(msg),
        }
    }

    /// The process exit code for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Input(_) => 2,
            Error::Resumable(_) => 3,
            Error::Internal(_) => 1,
        }
    }
}

/// What an I/O call was doing, for [`Error::io`]: its verb in the message, and whether it
/// reads (a missing file it reads is bad input, not a failure to retry).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Io {
    /// Reading a file.
    Read,
    /// Opening a file to read it.
    Open,
    /// Mapping a file into memory to read it.
    Map,
    /// Writing a file.
    Write,
    /// Creating a file or folder.
    Create,
    /// Removing a file.
    Remove,
    /// Listing a folder.
    List,
    /// Locking a file.
    Lock,
    /// Compressing data for a file.
    Compress,
    /// Removing the temporary files a killed run left in a folder.
    CleanTemporaries,
    /// Syncing a folder to disk.
    Sync,
    /// Emptying a folder.
    Clear,
}

impl Io {
    /// The verb in the message (`cannot read: …`).
    pub fn verb(self) -> &'static str {
        match self {
            Io::Read => "read",
            Io::Open => "open",
            Io::Map => "map",
            Io::Write => "write",
            Io::Create => "create",
            Io::Remove => "remove",
            Io::List => "list",
            Io::Lock => "lock",
            Io::Compress => "compress",
            Io::CleanTemporaries => "clean temporary files in",
            Io::Sync => "sync",
            Io::Clear => "clear",
        }
    }

    /// Whether it reads a file the user gave (or an earlier stage wrote).
    pub fn reads(self) -> bool {
        matches!(self, Io::Read | Io::Open)
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Input(m) | Error::Resumable(m) => f.write_str(m),
            Error::Internal(m) => write!(f, "internal error (please report): {m}"),
        }
    }
}

impl std::error::Error for Error {}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::ErrorKind;

    /// A missing file that was to be read is bad input (exit 2); missing elsewhere, or a full
    /// disk, is a failure a re-run may get past (exit 3) with a hint for the full disk.
    #[test]
    fn io_errors_are_classified_by_what_was_done() {
        let p = Path::new("region/a.laz");
        let missing = || std::io::Error::from(ErrorKind::NotFound);
        let e = Error::io(Io::Open, p, missing());
        assert_eq!(e.exit_code(), 2);
        assert!(
            e.to_string().starts_with("region/a.laz: cannot open: "),
            "{e}"
        );
        assert_eq!(Error::io(Io::Read, p, missing()).exit_code(), 2);
        assert_eq!(Error::io(Io::Remove, p, missing()).exit_code(), 3);
        assert_eq!(Error::io(Io::Map, p, missing()).exit_code(), 3);
        let full = Error::io(Io::Write, p, std::io::Error::from(ErrorKind::StorageFull));
        assert_eq!(full.exit_code(), 3);
        assert!(
            full.to_string().contains("free space on that disk"),
            "{full}"
        );
        let denied = || std::io::Error::from(ErrorKind::PermissionDenied);
        assert!(Error::io(Io::Create, p, denied())
            .to_string()
            .contains("make the folder writable"));
        assert!(!Error::io(Io::Read, p, denied())
            .to_string()
            .contains("writable"));
    }
}
