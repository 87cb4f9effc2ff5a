//! Atomic file replacement: write to a temporary sibling, fsync, rename into place.
//!
//! Readers of the destination see either the old file or the complete new one, never a
//! half-written file. The temporary lives in the destination's folder (so the final
//! `rename` never crosses file systems) and is named `.<file name>.<pid>.<counter>.tmp`.
//!
//! Two levels: [`write_atomically`] writes and renames one file; [`stage`] writes and
//! fsyncs the temporary and returns a [`Staged`] file whose [`Staged::commit`] renames it,
//! so a caller can write every output of a job first and only then replace the old ones.
//!
//! Every temporary that exists is recorded in a process-wide list until it is renamed or
//! removed. [`abandon_all`] removes them all and refuses new ones: a signal handler calls
//! it before it ends the process at once, so that no temporary is left behind.
//!
//! `rename` replaces the destination's directory entry: when the destination is a
//! symbolic link, the link itself is replaced and the file it pointed to is not touched;
//! a destination with several hard links loses only this name's link.

use std::ffi::OsString;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, ErrorKind};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

/// Capacity of the `BufWriter` handed to the caller's closure.
const BUFFER_CAPACITY: usize = 1 << 20;

/// At most this many bytes of the destination's file name go into the temporary's name,
/// so that the temporary name stays well below common 255-byte file name limits.
const MAX_NAME_PART: usize = 96;

/// Distinguishes temporaries of concurrent or successive calls within one process.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// The temporaries that exist now, and whether new ones are refused.
struct InFlight {
    paths: Vec<PathBuf>,
    closed: bool,
}

type Registry = Mutex<InFlight>;

static IN_FLIGHT: Registry = Mutex::new(InFlight {
    paths: Vec::new(),
    closed: false,
});

fn lock(registry: &'static Registry) -> MutexGuard<'static, InFlight> {
    // A panic while the lock is held cannot leave the list inconsistent (every
    // operation on it is a single push or remove), so a poisoned lock is still usable.
    registry.lock().unwrap_or_else(|e| e.into_inner())
}

/// Removes every temporary that exists now and refuses to create new ones (they fail
/// with `ErrorKind::Interrupted`); returns how many were removed.
///
/// For a handler that ends the process right after: the list's lock is taken before
/// the removal, so no writer can create a temporary that this call misses. A writer
/// that is writing into a removed temporary gets an error when it renames it.
pub fn abandon_all() -> usize {
    abandon_in(&IN_FLIGHT)
}

fn abandon_in(registry: &'static Registry) -> usize {
    let mut list = lock(registry);
    list.closed = true;
    let mut removed = 0;
    for p in list.paths.drain(..) {
        if fs::remove_file(&p).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// The temporaries that exist now (for tests and diagnostics).
pub fn temporaries() -> Vec<PathBuf> {
    lock(&IN_FLIGHT).paths.clone()
}

/// Whether `name` has the form of a temporary of this module (`.<name>.<pid>.<n>.tmp`).
pub fn is_temporary_name(name: &std::ffi::OsStr) -> bool {
    let s = name.to_string_lossy();
    let Some(inner) = s.strip_prefix('.').and_then(|r| r.strip_suffix(".tmp")) else {
        return false;
    };
    let mut parts = inner.rsplitn(3, '.');
    let numeric =
        |p: Option<&str>| p.is_some_and(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()));
    numeric(parts.next()) && numeric(parts.next()) && parts.next().is_some_and(|n| !n.is_empty())
}

/// Removes the temporary file when dropped, unless it has been renamed into place.
struct TempGuard {
    path: PathBuf,
    armed: bool,
    registry: &'static Registry,
}

impl TempGuard {
    /// Creates the temporary file (`create_new`) and records it, unless new ones are refused.
    fn create(registry: &'static Registry, path: PathBuf) -> io::Result<(TempGuard, File)> {
        let mut list = lock(registry);
        if list.closed {
            return Err(io::Error::new(
                ErrorKind::Interrupted,
                format!("{}: not written: the process is stopping", path.display()),
            ));
        }
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)?;
        list.paths.push(path.clone());
        Ok((
            TempGuard {
                path,
                armed: true,
                registry,
            },
            file,
        ))
    }

    fn forget(&self) {
        let mut list = lock(self.registry);
        if let Some(i) = list.paths.iter().position(|p| *p == self.path) {
            list.paths.swap_remove(i);
        }
    }
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            // Best effort: the original error (or panic) is what the caller needs to see.
            let _ = fs::remove_file(&self.path);
        }
        self.forget();
    }
}

/// Builds the temporary's file name: `.<name>.<pid>.<counter>.tmp`.
fn temp_name(file_name: &std::ffi::OsStr) -> OsString {
    let lossy = file_name.to_string_lossy();
    let mut cut = lossy.len().min(MAX_NAME_PART);
    while !lossy.is_char_boundary(cut) {
        cut -= 1;
    }
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    OsString::from(format!(
        ".{}.{}.{}.tmp",
        &lossy[..cut],
        std::process::id(),
        n
    ))
}

/// A complete, fsynced temporary file waiting to replace its destination.
///
/// Dropping it without [`Staged::commit`] removes the temporary and leaves the
/// destination as it was.
pub struct Staged {
    guard: TempGuard,
    dest: PathBuf,
    dir: PathBuf,
}

impl std::fmt::Debug for Staged {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Staged")
            .field("dest", &self.dest)
            .field("temporary", &self.guard.path)
            .finish()
    }
}

impl Staged {
    /// The destination this file will replace.
    pub fn destination(&self) -> &Path {
        &self.dest
    }

    /// Renames the temporary into place (replacing any existing file there) and
    /// fsyncs the folder.
    ///
    /// # Errors
    ///
    /// The rename's error; the temporary is then removed and the destination is as it was.
    pub fn commit(mut self) -> io::Result<()> {
        fs::rename(&self.guard.path, &self.dest)?;
        self.guard.armed = false;
        // Make the rename itself durable. Some file systems refuse to fsync a directory; the
        // new file is already in place at this point, so such a failure is not reported.
        #[cfg(unix)]
        if let Ok(d) = File::open(&self.dir) {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

/// Writes the future contents of `path` to a temporary file in the same folder (name
/// starting with '.' and ending ".tmp") and fsyncs it; [`Staged::commit`] then renames
/// it into place. On any error the temporary is removed and `path` is untouched.
///
/// The destination folder must already exist (it is not created here). If `write` panics,
/// the temporary is removed as well while unwinding.
///
/// # Errors
///
/// Returns an error if `path` has no file name, its folder does not exist, the temporary
/// cannot be created (also after [`abandon_all`]), `write` fails, or flushing or syncing fails.
pub fn stage<F>(path: &Path, write: F) -> io::Result<Staged>
where
    F: FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
{
    stage_in(&IN_FLIGHT, path, write)
}

fn stage_in<F>(registry: &'static Registry, path: &Path, write: F) -> io::Result<Staged>
where
    F: FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
{
    let file_name = path.file_name().ok_or_else(|| {
        io::Error::new(
            ErrorKind::InvalidInput,
            format!("{}: path does not name a file", path.display()),
        )
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(io::Error::new(
            ErrorKind::NotFound,
            format!(
                "{}: destination folder {} does not exist",
                path.display(),
                dir.display()
            ),
        ));
    }

    let (guard, file) = TempGuard::create(registry, dir.join(temp_name(file_name)))?;
    let mut writer = BufWriter::with_capacity(BUFFER_CAPACITY, file);
    write(&mut writer)?;
    let file: File = writer.into_inner().map_err(|e| e.into_error())?;
    file.sync_all()?;
    drop(file);
    Ok(Staged {
        guard,
        dest: path.to_path_buf(),
        dir: dir.to_path_buf(),
    })
}

/// Writes `path` through a temporary file in the same folder (name starting with '.' and ending ".tmp"), fsyncs it, renames it into place; on any error the temporary is removed and an existing file at `path` is untouched.
///
/// The destination folder must already exist (it is not created here). If `write` panics,
/// the temporary is removed as well while unwinding. Same as [`stage`] then [`Staged::commit`].
///
/// # Errors
///
/// Returns an error if `path` has no file name, its folder does not exist, the temporary
/// cannot be created, `write` fails, or flushing, syncing or renaming fails.
pub fn write_atomically<F>(path: &Path, write: F) -> std::io::Result<()>
where
    F: FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
{
    stage(path, write)?.commit()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_new_file_and_replaces_existing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.ply");
        write_atomically(&p, |w| w.write_all(b"first")).unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"first");
        write_atomically(&p, |w| w.write_all(b"second")).unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"second");
        assert_eq!(entries(dir.path()), vec!["out.ply".to_string()]);
    }

    #[test]
    fn closure_error_leaves_old_file_and_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("keep.ply");
        fs::write(&p, b"old content").unwrap();
        let err = write_atomically(&p, |w| {
            w.write_all(&[7u8; 3 << 20])?; // more than the buffer: reaches the temp file
            Err(io::Error::other("boom"))
        })
        .unwrap_err();
        assert_eq!(err.to_string(), "boom");
        assert_eq!(fs::read(&p).unwrap(), b"old content");
        assert_eq!(entries(dir.path()), vec!["keep.ply".to_string()]);
    }

    #[test]
    fn panic_in_closure_removes_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.ply");
        let r = std::panic::catch_unwind(|| {
            let _ = write_atomically(&p, |_w| panic!("inside closure"));
        });
        assert!(r.is_err());
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn temp_is_hidden_unique_and_in_same_folder() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("name.ply");
        let mut seen = None;
        write_atomically(&p, |_w| {
            let names = entries(dir.path());
            assert_eq!(names.len(), 1);
            let n = names[0].clone();
            assert!(n.starts_with(".name.ply."), "{n}");
            assert!(n.ends_with(".tmp"), "{n}");
            assert!(n.contains(&format!(".{}.", std::process::id())), "{n}");
            seen = Some(n);
            Ok(())
        })
        .unwrap();
        let first = seen.unwrap();
        let mut second = String::new();
        write_atomically(&p, |_w| {
            second = entries(dir.path())
                .into_iter()
                .find(|n| n.ends_with(".tmp"))
                .unwrap();
            Ok(())
        })
        .unwrap();
        assert_ne!(first, second);
    }

    #[test]
    fn missing_folder_fails_and_creates_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("no_such_dir").join("x.ply");
        let err = write_atomically(&p, |w| w.write_all(b"x")).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::NotFound);
        assert!(err.to_string().contains("does not exist"), "{err}");
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn path_without_file_name_fails() {
        let err = write_atomically(Path::new("/"), |_w| Ok(())).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::InvalidInput);
    }

    #[test]
    fn rename_failure_removes_temp() {
        // Destination is an existing non-empty folder: rename must fail.
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("taken");
        fs::create_dir(&target).unwrap();
        fs::write(target.join("inner"), b"x").unwrap();
        assert!(write_atomically(&target, |w| w.write_all(b"data")).is_err());
        assert_eq!(entries(dir.path()), vec!["taken".to_string()]);
    }

    fn fresh_registry() -> &'static Registry {
        Box::leak(Box::new(Mutex::new(InFlight {
            paths: Vec::new(),
            closed: false,
        })))
    }

    #[test]
    fn staged_files_replace_only_on_commit_and_vanish_when_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.ply");
        let b = dir.path().join("b.ply");
        fs::write(&a, b"old a").unwrap();
        let sa = stage(&a, |w| w.write_all(b"new a")).unwrap();
        let sb = stage(&b, |w| w.write_all(b"new b")).unwrap();
        assert_eq!(sa.destination(), a.as_path());
        // Staged, not yet committed: the old file is intact, the temporaries are listed.
        assert_eq!(fs::read(&a).unwrap(), b"old a");
        assert!(!b.exists());
        let listed = temporaries();
        for s in [&sa, &sb] {
            assert!(listed.contains(&s.guard.path), "{listed:?}");
        }
        sa.commit().unwrap();
        drop(sb);
        assert_eq!(fs::read(&a).unwrap(), b"new a");
        assert_eq!(entries(dir.path()), vec!["a.ply".to_string()]);
        let listed = temporaries();
        assert!(
            !listed.iter().any(|p| p.starts_with(dir.path())),
            "{listed:?}"
        );
    }

    #[test]
    fn abandon_removes_temporaries_and_refuses_new_ones() {
        let registry = fresh_registry();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.ply");
        fs::write(&p, b"old").unwrap();
        let staged = stage_in(registry, &p, |w| w.write_all(b"new")).unwrap();
        assert_eq!(entries(dir.path()).len(), 2);
        assert_eq!(abandon_in(registry), 1);
        assert_eq!(entries(dir.path()), vec!["x.ply".to_string()]);
        // The removed temporary can no longer replace the destination.
        assert!(staged.commit().is_err());
        assert_eq!(fs::read(&p).unwrap(), b"old");
        let err = stage_in(registry, &p, |w| w.write_all(b"newer")).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Interrupted);
        assert_eq!(entries(dir.path()), vec!["x.ply".to_string()]);
        assert!(lock(registry).paths.is_empty());
    }

    #[cfg(unix)]
    #[test]
    fn a_symlinked_destination_is_replaced_not_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("input.ply");
        fs::write(&target, b"precious").unwrap();
        let link = dir.path().join("link.ply");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write_atomically(&link, |w| w.write_all(b"output")).unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"precious");
        assert!(!fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(fs::read(&link).unwrap(), b"output");
    }

    #[test]
    fn temporary_names_are_recognised() {
        let n = temp_name(std::ffi::OsStr::new("out.ply"));
        assert!(is_temporary_name(&n), "{n:?}");
        assert!(!is_temporary_name(std::ffi::OsStr::new("out.ply")));
        assert!(!is_temporary_name(std::ffi::OsStr::new(".notes.tmp")));
        assert!(is_temporary_name(std::ffi::OsStr::new(".a.b.ply.12.3.tmp")));
    }
}
