//! One live runtime per instance: an exclusive, advisory file lock held for the whole run.
//!
//! Two runtimes on one instance would share the PD's services (two PD loops writing one
//! robot's `LowState`, two policies writing its targets): the second is refused instead. The
//! lock is `flock(2)` on `$TMPDIR/doggy-rt-<uid>/<instance>.lock`; the kernel drops it when
//! the process dies in any way (`kill -9` included), so a crash never leaves a stale lock
//! behind. The file holds the owner's pid for the error message. Tools that only attach to an
//! instance (subscribers, tests) do not take it.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::PathBuf;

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
    /// The lock file could not be created or locked.
    #[error("cannot create the instance lock {path}")]
    Io {
        /// The lock file.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
}

/// Held for as long as the runtime runs; dropping it releases the instance.
#[derive(Debug)]
pub struct InstanceLock {
    _file: File,
    path: PathBuf,
}

/// Directory of the lock files of this user: `$TMPDIR/doggy-rt-<uid>`, mode 0700.
pub fn lock_dir() -> PathBuf {
    // SAFETY: getuid has no preconditions and cannot fail.
    let uid = unsafe { libc::getuid() };
    std::env::temp_dir().join(format!("doggy-rt-{uid}"))
}

impl InstanceLock {
    /// Claim `instance`, or fail naming the runtime that holds it.
    pub fn acquire(instance: &str) -> Result<Self, LockError> {
        let dir = lock_dir();
        let path = dir.join(format!("{instance}.lock"));
        let io = |source| LockError::Io {
            path: path.display().to_string(),
            source,
        };
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(&dir)
            .map_err(io)?;
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o600)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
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
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        writeln!(file, "{}", std::process::id()).map_err(io)?;
        Ok(Self { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &std::path::Path {
        &self.path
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
        drop(lock);
        InstanceLock::acquire(&inst).expect("free again once dropped");
    }
}
