//! One live runtime per instance: an exclusive, advisory file lock held for the whole run.
//!
//! Two runtimes on one instance would share the PD's services (two PD loops writing one
//! robot's `LowState`, two policies writing its targets): the second is refused instead. The
//! lock is `flock(2)` on `<runtime dir>/<instance>.lock` — the user's private directory of
//! [`crate::runtime_dir`], the same whatever `$TMPDIR` or the working directory, beside
//! the bus's own iceoryx2 root — so a second start from any shell meets the first one's lock.
//! The kernel drops the lock when the process dies in any way (`kill -9` included), so a
//! crash never leaves a held lock behind; the file holds the owner's pid for the error
//! message, and files of instances no runtime holds are removed when the next runtime starts.
//! Tools that only attach to an instance (subscribers, tests) do not take it.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use crate::runtime_dir::{self, RuntimeDirError};

/// Why the instance could not be claimed.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another live runtime holds the instance.
    #[error(
        "instance `{instance}` is already in use by a running doggy-rt{owner} (lock {path}); stop it or pick another --instance"
    )]
    InUse {
        /// Instance name.
        instance: String,
        /// " (pid N)" when known.
        owner: String,
        /// The lock file.
        path: String,
    },
    /// The runtime directory is not private, or the lock file could not be opened.
    #[error(transparent)]
    Dir(#[from] RuntimeDirError),
    /// The lock file could not be locked or written.
    #[error("cannot take the instance lock {path}")]
    Io {
        /// The lock file.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
}

/// Held for as long as the runtime runs; dropping it releases the instance and removes its
/// file.
#[derive(Debug)]
pub struct InstanceLock {
    file: File,
    path: PathBuf,
}

/// Directory of the lock files of this user (see [`crate::runtime_dir`]).
pub fn lock_dir() -> Result<PathBuf, RuntimeDirError> {
    runtime_dir::path()
}

/// The lock file of `instance`.
pub fn lock_path(instance: &str) -> Result<PathBuf, RuntimeDirError> {
    Ok(lock_dir()?.join(format!("{instance}.lock")))
}

/// The pid of the live runtime that holds `instance`, if any (from its lock file; a pid
/// that no longer runs is no holder).
pub fn holder_pid(instance: &str) -> Option<u32> {
    let pid: u32 = std::fs::read_to_string(lock_path(instance).ok()?)
        .ok()?
        .trim()
        .parse()
        .ok()?;
    Path::new(&format!("/proc/{pid}")).exists().then_some(pid)
}

/// Does `file` (locked by us) still have the name `path`? A runtime that removed a stale
/// lock file between our open and our lock would leave us holding a nameless inode.
fn still_named(file: &File, path: &Path) -> bool {
    match (file.metadata(), std::fs::symlink_metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

impl InstanceLock {
    /// Claim `instance`, or fail naming the runtime that holds it.
    pub fn acquire(instance: &str) -> Result<Self, LockError> {
        let path = lock_path(instance)?;
        let io = |source| LockError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut file = loop {
            let mut file = runtime_dir::open_private_file(&path, false)?;
            match file.try_lock() {
                Ok(()) if still_named(&file, &path) => break file,
                Ok(()) => continue, // removed under us as stale: take the new file
                Err(std::fs::TryLockError::WouldBlock) => {
                    let mut text = String::new();
                    let _ = file.read_to_string(&mut text);
                    let owner = text
                        .trim()
                        .parse::<u32>()
                        .map_or(String::new(), |pid| format!(" (pid {pid})"));
                    return Err(LockError::InUse {
                        instance: instance.to_string(),
                        owner,
                        path: path.display().to_string(),
                    });
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
            }
        };
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        writeln!(file, "{}", std::process::id()).map_err(io)?;
        remove_stale_locks(&path);
        Ok(Self { file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for InstanceLock {
    fn drop(&mut self) {
        // Still locked while it is unlinked: a runtime starting now either fails on our lock
        // or, having opened the file, sees it lost its name and opens a fresh one.
        if still_named(&self.file, &self.path) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Remove the lock files of instances no runtime holds (left by runtimes that were killed:
/// one file per instance name ever used would pile up otherwise). Each is locked before it
/// is unlinked, so a live runtime's lock is never removed.
fn remove_stale_locks(ours: &Path) {
    let Some(dir) = ours.parent() else { return };
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let p = entry.path();
        if p == ours || p.extension().is_none_or(|e| e != "lock") {
            continue;
        }
        let Ok(file) = runtime_dir::open_private_file(&p, false) else {
            continue;
        };
        if file.try_lock().is_ok() && still_named(&file, &p) {
            let _ = std::fs::remove_file(&p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_claim_is_refused_naming_the_owner_and_a_dropped_lock_is_free() {
        let inst = format!("locktest-{}", std::process::id());
        let lock = InstanceLock::acquire(&inst).unwrap();
        let err = InstanceLock::acquire(&inst).unwrap_err().to_string();
        assert!(
            err.contains(&inst)
                && err.contains("already in use")
                && err.contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(lock.path()).unwrap().permissions().mode();
        assert_eq!(mode & 0o077, 0, "lock file mode {mode:o}");
        let path = lock.path().to_path_buf();
        drop(lock);
        assert!(!path.exists(), "a released lock leaves no file");
        InstanceLock::acquire(&inst).expect("free again once dropped");
    }

    #[test]
    fn the_lock_files_of_dead_runtimes_are_removed_and_held_ones_kept() {
        let pid = std::process::id();
        let dead = lock_path(&format!("lockdead-{pid}")).unwrap();
        std::fs::write(&dead, "999999\n").unwrap();
        let held = InstanceLock::acquire(&format!("lockheld-{pid}")).unwrap();
        let _next = InstanceLock::acquire(&format!("locknext-{pid}")).unwrap();
        assert!(!dead.exists(), "a lock nobody holds is removed");
        assert!(held.path().exists(), "a held lock is kept");
    }
}
