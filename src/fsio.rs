//! Atomic file writes: a checkpoint is either the old file or the new one, never half of each.

use std::fs::{self, File};
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

use crate::{Error, Result};

/// The fault-injection hook's variable: `GIRL_CRASH_AT=N` aborts the process (no destructors,
/// no flushing: as a `SIGKILL` or a power cut would) at the N-th crash point, counted from 1
/// over the whole process. The crash points are inside every [`atomic_write`] (after the
/// temporary file is written, after it is renamed) and before every file a run deletes. The
/// fault-injection test (`tests/faults.rs`) uses it; unset, it costs one atomic add per write.
pub const CRASH_VAR: &str = "GIRL_CRASH_AT";

/// A crash point of the fault-injection hook ([`CRASH_VAR`]).
pub fn crash_point() {
    static AT: OnceLock<Option<u64>> = OnceLock::new();
    static SEEN: AtomicU64 = AtomicU64::new(0);
    let at = AT.get_or_init(|| {
        std::env::var(CRASH_VAR)
            .ok()
            .and_then(|v| v.trim().parse().ok())
    });
    if let Some(at) = *at {
        if SEEN.fetch_add(1, Ordering::SeqCst) + 1 == at {
            eprintln!("{CRASH_VAR}={at}: aborting at this crash point");
            std::process::abort();
        }
    }
}

/// Removes a file the run no longer needs (a crash point first); a missing file is not an error.
pub fn remove(path: &Path) {
    crash_point();
    let _ = fs::remove_file(path);
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory is written and
/// synced, then renamed over `path`, and the directory is synced. A crash at any point leaves
/// either the previous contents or the new ones.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path
        .file_name()
        .ok_or_else(|| Error::corrupt(path, "not a file path"))?;
    // unique per process and call: two threads writing the same file must not share one
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{n}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| -> std::io::Result<()> {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        crash_point();
        fs::rename(&tmp, path)?;
        crash_point();
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(())
}

/// Reads a whole file, naming it in the error.
pub fn read(path: &Path) -> Result<Vec<u8>> {
    fs::read(path).map_err(|e| Error::io(path, e))
}

/// Reads a JSON file; a file that does not parse is [`Error::Corrupt`] naming it.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    serde_json::from_slice(&read(path)?).map_err(|e| Error::corrupt(path, e.to_string()))
}

/// Writes `value` as pretty JSON with [`atomic_write`].
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let json = serde_json::to_vec_pretty(value)
        .map_err(|e| girl_traits::Error::external(format!("encoding {}", path.display()), e))?;
    atomic_write(path, &json)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_whole_files_and_leaves_no_temp() {
        let dir = std::env::temp_dir().join(format!("girl-fsio-{}", std::process::id()));
        let p = dir.join("a.bin");
        atomic_write(&p, b"first").unwrap();
        atomic_write(&p, b"second").unwrap();
        assert_eq!(read(&p).unwrap(), b"second");
        let names: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        fs::remove_dir_all(&dir).unwrap();
    }
}
