//! Atomic file writes: write to a temporary file in the destination folder, flush it to disk, then
//! rename it over the destination. Readers see either the old file or the new one, never a part.

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Crash testing: with `CITYTILE_CRASH_AT_WRITE=n` in the environment, the process aborts at
/// its n-th atomic write (counting from 1), leaving that file half-written under its
/// temporary name, as a power loss or SIGKILL at that moment would. Tests use it to crash a
/// build at every write in turn and check that the re-run finishes with identical output.
fn crash_point(tmp: &Path) {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::OnceLock;
    static AT: OnceLock<Option<u64>> = OnceLock::new();
    static COUNT: AtomicU64 = AtomicU64::new(0);
    let Some(at) = *AT.get_or_init(|| {
        std::env::var("CITYTILE_CRASH_AT_WRITE")
            .ok()
            .and_then(|v| v.parse().ok())
    }) else {
        return;
    };
    if COUNT.fetch_add(1, Ordering::SeqCst) + 1 == at {
        if let Ok(f) = fs::OpenOptions::new().write(true).open(tmp) {
            let half = f.metadata().map_or(0, |m| m.len() / 2);
            let _ = f.set_len(half);
        }
        eprintln!(
            "CITYTILE_CRASH_AT_WRITE={at}: aborting before {}",
            tmp.display()
        );
        std::process::abort();
    }
}

/// A file being written that becomes visible at `path` only when [`AtomicFile::commit`] is called.
/// Dropping it without committing removes the temporary file.
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    file: Option<io::BufWriter<File>>,
}

impl AtomicFile {
    /// Starts writing `path` through a temporary sibling (`.name.tmp-<pid>-<n>`).
    pub fn create(path: &Path) -> io::Result<AtomicFile> {
        use std::sync::atomic::{AtomicU64, Ordering};
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let name = path
            .file_name()
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?;
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = path.with_file_name(format!(
            ".{}.tmp-{}-{}",
            name.to_string_lossy(),
            std::process::id(),
            n
        ));
        let file = File::create(&tmp)?;
        Ok(AtomicFile {
            path: path.to_path_buf(),
            tmp,
            file: Some(io::BufWriter::with_capacity(1 << 20, file)),
        })
    }

    /// Where the file will appear.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flushes, syncs and renames the file into place, then syncs the folder so the rename survives
    /// a power loss.
    pub fn commit(mut self) -> io::Result<()> {
        let file = self.file.take().expect("committed once");
        let file = file.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        crash_point(&self.tmp);
        fs::rename(&self.tmp, &self.path)?;
        sync_dir(self.path.parent().unwrap_or(Path::new(".")))
    }
}

impl AtomicFile {
    /// Flushes the data and asks the OS to start writing it to disk, without waiting, and
    /// leaves the file under its temporary name. [`PendingFile::finish`] later waits for the
    /// data and renames it into place, so many files can reach the disk in parallel while the
    /// caller computes, and a final name never holds a partial file.
    pub fn into_pending(mut self) -> io::Result<PendingFile> {
        let file = self.file.take().expect("not committed");
        let file = file.into_inner().map_err(|e| e.into_error())?;
        start_writeback(&file);
        Ok(PendingFile {
            path: self.path.clone(),
            tmp: self.tmp.clone(),
        })
    }

    /// Like [`AtomicFile::into_pending`], but the file will appear at `path` (in the same
    /// folder) instead: for files named by a digest of what was written.
    pub fn into_pending_at(mut self, path: &Path) -> io::Result<PendingFile> {
        if path.parent() != self.path.parent() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("{} is not beside {}", path.display(), self.path.display()),
            ));
        }
        self.path = path.to_path_buf();
        self.into_pending()
    }
}

#[cfg(target_os = "linux")]
fn start_writeback(f: &File) {
    use std::os::fd::AsRawFd;
    // SAFETY: a valid open descriptor; the call only schedules writeback.
    unsafe {
        libc::sync_file_range(f.as_raw_fd(), 0, 0, libc::SYNC_FILE_RANGE_WRITE);
    }
}

#[cfg(not(target_os = "linux"))]
fn start_writeback(_: &File) {}

/// A fully written file under its temporary name, on its way to disk.
#[derive(Debug)]
pub struct PendingFile {
    path: PathBuf,
    tmp: PathBuf,
}

impl PendingFile {
    /// Waits until the data is on disk and renames the file into place. Sync the folder
    /// afterwards ([`sync_dir`]) to make the renames durable.
    pub fn finish(self) -> io::Result<()> {
        File::open(&self.tmp)?.sync_all()?;
        crash_point(&self.tmp);
        fs::rename(&self.tmp, &self.path)
    }
    /// Where the file will be.
    pub fn path(&self) -> &Path {
        &self.path
    }
    /// Removes the temporary file.
    pub fn abandon(self) {
        let _ = fs::remove_file(&self.tmp);
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file.as_mut().expect("not committed").write(buf)
    }
    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        self.file.as_mut().expect("not committed").write_all(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.file.as_mut().expect("not committed").flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(bytes)?;
    f.commit()
}

/// Writes `bytes` to `path` atomically unless the file already holds exactly them (an index
/// that did not change keeps its modification time, and nothing is written). Returns whether
/// it wrote.
pub fn write_if_changed(path: &Path, bytes: &[u8]) -> io::Result<bool> {
    match fs::metadata(path) {
        Ok(m) if m.len() == bytes.len() as u64 && fs::read(path)? == bytes => Ok(false),
        _ => write_atomic(path, bytes).map(|()| true),
    }
}

/// Removes the temporary files (`.name.tmp-…`) that a killed run left in `dir` and returns how
/// many it removed. Call it only while no other process writes into `dir`.
pub fn remove_temporaries(dir: &Path) -> io::Result<usize> {
    remove_temporaries_of(dir, |_| true)
}

/// Like [`remove_temporaries`], but only the temporaries of files whose final name satisfies
/// `target` (a job that shares the folder sweeps only what it would write itself).
pub fn remove_temporaries_of(dir: &Path, target: impl Fn(&str) -> bool) -> io::Result<usize> {
    let mut removed = 0;
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(e),
    };
    for e in entries {
        let e = e?;
        let name = e.file_name();
        let name = name.to_string_lossy();
        let Some((final_name, _)) = name.strip_prefix('.').and_then(|n| n.rsplit_once(".tmp-"))
        else {
            continue;
        };
        if target(final_name) && e.file_type()?.is_file() {
            fs::remove_file(e.path())?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// Makes a completed rename in `dir` durable.
pub fn sync_dir(dir: &Path) -> io::Result<()> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    File::open(dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commit_replaces_and_drop_discards() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_atomic(&p, b"one").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"one");
        {
            let mut f = AtomicFile::create(&p).unwrap();
            f.write_all(b"two, never committed").unwrap();
        }
        assert_eq!(fs::read(&p).unwrap(), b"one");
        let leftovers: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "temporary file left behind");
        write_atomic(&p, b"three").unwrap();
        let before = fs::metadata(&p).unwrap().modified().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(20));
        assert!(!write_if_changed(&p, b"three").unwrap());
        assert_eq!(fs::metadata(&p).unwrap().modified().unwrap(), before);
        assert!(write_if_changed(&p, b"three!").unwrap());
        write_atomic(&p, b"three").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"three");

        let mut f = AtomicFile::create(&p).unwrap();
        f.write_all(b"four").unwrap();
        let pending = f.into_pending().unwrap();
        assert_eq!(
            fs::read(&p).unwrap(),
            b"three",
            "not in place before finish"
        );
        pending.finish().unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"four");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);

        // A killed writer's temporary is swept; finished files stay.
        let mut f = AtomicFile::create(&p).unwrap();
        f.write_all(b"five").unwrap();
        std::mem::forget(f);
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 2);
        assert_eq!(remove_temporaries(dir.path()).unwrap(), 1);
        assert_eq!(fs::read(&p).unwrap(), b"four");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
