//! Atomic file replacement: write to a temporary sibling, fsync, rename into place.
//!
//! Readers of the destination see either the old file or the complete new one, never a
//! half-written file. The temporary lives in the destination's folder (so the final
//! `rename` never crosses file systems) and is named `.<file name>.<pid>.<counter>.tmp`.

use std::ffi::OsString;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, ErrorKind};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Capacity of the `BufWriter` handed to the caller's closure.
const BUFFER_CAPACITY: usize = 1 << 20;

/// At most this many bytes of the destination's file name go into the temporary's name,
/// so that the temporary name stays well below common 255-byte file name limits.
const MAX_NAME_PART: usize = 96;

/// Distinguishes temporaries of concurrent or successive calls within one process.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Removes the temporary file when dropped, unless it has been renamed into place.
struct TempGuard {
    path: PathBuf,
    armed: bool,
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            // Best effort: the original error (or panic) is what the caller needs to see.
            let _ = fs::remove_file(&self.path);
        }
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

/// Writes `path` through a temporary file in the same folder (name starting with '.' and ending ".tmp"), fsyncs it, renames it into place; on any error the temporary is removed and an existing file at `path` is untouched.
///
/// The destination folder must already exist (it is not created here). If `write` panics,
/// the temporary is removed as well while unwinding.
///
/// # Errors
///
/// Returns an error if `path` has no file name, its folder does not exist, the temporary
/// cannot be created, `write` fails, or flushing, syncing or renaming fails.
pub fn write_atomically<F>(path: &Path, write: F) -> std::io::Result<()>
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

    let tmp_path = dir.join(temp_name(file_name));
    let file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp_path)?;
    let mut guard = TempGuard {
        path: tmp_path,
        armed: true,
    };

    let mut writer = BufWriter::with_capacity(BUFFER_CAPACITY, file);
    write(&mut writer)?;
    let file: File = writer.into_inner().map_err(|e| e.into_error())?;
    file.sync_all()?;
    drop(file);

    fs::rename(&guard.path, path)?;
    guard.armed = false;

    // Make the rename itself durable. Some file systems refuse to fsync a directory; the
    // new file is already in place at this point, so such a failure is not reported.
    #[cfg(unix)]
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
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
}
