//! One writer per run directory: `LOCK` holds the owner's pid while a [`crate::trainer::Trainer`]
//! has the directory open. A second writer gets [`Error::Locked`] naming the owner; a lock left by
//! a process that no longer runs is taken over with a warning.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// The lock file's name in a run directory.
pub const LOCK_FILE: &str = "LOCK";

/// Holds `dir/LOCK` until dropped.
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

/// Whether process `pid` runs on this machine (`/proc/<pid>` on Linux, `kill(pid, 0)`-like
/// probing elsewhere is not available without libc: other systems treat every lock as live).
fn alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        let stat = Path::new("/proc").join(pid.to_string()).join("stat");
        match std::fs::read_to_string(stat) {
            // a zombie (state Z) has exited: its lock is stale
            Ok(s) => s
                .rsplit_once(')')
                .and_then(|(_, rest)| rest.split_whitespace().next())
                .is_none_or(|state| state != "Z"),
            Err(_) => false,
        }
    } else {
        true
    }
}

impl RunLock {
    /// Takes `dir/LOCK` for this process (creating `dir`). Fails with [`Error::Locked`] when a
    /// running process holds it; a lock of a dead process is taken over with a warning.
    pub fn acquire(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join(LOCK_FILE);
        let me = std::process::id();
        for _ in 0..3 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    writeln!(f, "{me}").map_err(|e| Error::io(&path, e))?;
                    f.sync_all().map_err(|e| Error::io(&path, e))?;
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = std::fs::read_to_string(&path).unwrap_or_default();
                    match text.trim().parse::<u32>() {
                        Ok(pid) if alive(pid) => {
                            return Err(Error::Locked {
                                path: path.clone(),
                                pid,
                            })
                        }
                        Ok(pid) => eprintln!(
                            "warning: {} was left by process {pid}, which no longer runs; taking it over",
                            path.display()
                        ),
                        // a lock being written right now reads empty: give its writer a moment
                        Err(_) if text.is_empty() => {
                            std::thread::sleep(std::time::Duration::from_millis(50));
                            if std::fs::read_to_string(&path).is_ok_and(|t| !t.trim().is_empty()) {
                                continue;
                            }
                            eprintln!(
                                "warning: {} is empty; taking it over",
                                path.display()
                            );
                        }
                        Err(_) => eprintln!(
                            "warning: {} does not hold a pid ({text:?}); taking it over",
                            path.display()
                        ),
                    }
                    std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
                }
                Err(e) => return Err(Error::io(&path, e)),
            }
        }
        Err(Error::Locked {
            path: path.clone(),
            pid: std::fs::read_to_string(&path)
                .ok()
                .and_then(|t| t.trim().parse().ok())
                .unwrap_or(0),
        })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // only our own lock is removed (a takeover by another process leaves its file alone)
        let mine = std::fs::read_to_string(&self.path)
            .ok()
            .and_then(|t| t.trim().parse::<u32>().ok())
            == Some(std::process::id());
        if mine {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("girl-lock-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_held_lock_refuses_a_second_writer_and_a_stale_one_is_taken_over() {
        let dir = tmp("held");
        let lock = RunLock::acquire(&dir).unwrap();
        let err = RunLock::acquire(&dir).unwrap_err();
        assert!(
            matches!(&err, Error::Locked { pid, .. } if *pid == std::process::id()),
            "{err}"
        );
        assert!(err.to_string().contains(&std::process::id().to_string()));
        drop(lock);
        assert!(!dir.join(LOCK_FILE).exists());
        // a dead owner: a pid above Linux's pid_max
        std::fs::write(dir.join(LOCK_FILE), "4194305\n").unwrap();
        let lock = RunLock::acquire(&dir).unwrap();
        let held = std::fs::read_to_string(lock.path()).unwrap();
        assert_eq!(held.trim(), std::process::id().to_string());
        drop(lock);
        // garbage is taken over too
        std::fs::write(dir.join(LOCK_FILE), "not a pid").unwrap();
        drop(RunLock::acquire(&dir).unwrap());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
