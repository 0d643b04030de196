//! The directory a user's runtimes share and no one else can touch: the instance locks, the
//! isolated children's stats files and the iceoryx2 root of the bus.
//!
//! Its path depends only on the user id — never on `$TMPDIR`, `$XDG_RUNTIME_DIR` or the
//! working directory — so every process of one user (a runtime, its children, `top`,
//! `command`, `reset`, `record`) finds the same locks and the same bus from any shell:
//! - root: `/run/doggy-rt`;
//! - another user: `/run/user/<uid>/doggy-rt` when systemd's per-user runtime directory
//!   exists (owned by the user, 0700), else `/tmp/doggy-rt-<uid>`.
//!
//! Before use it is checked with `lstat`: a real directory (not a symlink), owned by the
//! user, mode 0700 (nothing for group or others). A directory another local user pre-created
//! (to plant a symlink, or to delete the bus's files under a running robot) is refused with an
//! error that says what is wrong, never "fixed". Files in it are opened with `O_NOFOLLOW`.
//!
//! ```
//! let dir = doggy_bus::runtime_dir::path().unwrap();
//! assert!(dir.is_absolute());
//! ```

use std::fs::{File, OpenOptions};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Why the runtime directory (or a file in it) cannot be used.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RuntimeDirError {
    /// The path exists and is not a directory we own with mode 0700.
    #[error("{path} {problem}: another local user could replace the files doggy-rt keeps there (locks, the bus); remove it if it is not yours, or make it yours with mode 0700")]
    Unsafe {
        /// The directory.
        path: String,
        /// What is wrong with it.
        problem: String,
    },
    /// The directory or a file could not be created or opened.
    #[error("cannot use {path}: {reason}")]
    Io {
        /// The path.
        path: String,
        /// The OS error.
        reason: String,
    },
}

fn uid() -> u32 {
    // SAFETY: getuid has no preconditions and cannot fail.
    unsafe { libc::getuid() }
}

/// Where this user's runtime directory lives (not created, not checked).
fn location() -> PathBuf {
    let uid = uid();
    if uid == 0 {
        return PathBuf::from("/run/doggy-rt");
    }
    let per_user = PathBuf::from(format!("/run/user/{uid}"));
    match std::fs::symlink_metadata(&per_user) {
        Ok(m) if m.is_dir() && m.uid() == uid && m.mode() & 0o077 == 0 => per_user.join("doggy-rt"),
        _ => PathBuf::from(format!("/tmp/doggy-rt-{uid}")),
    }
}

/// Check that `path` is a directory of this user's with mode 0700 (no symlink followed).
pub fn check_private_dir(path: &Path) -> Result<(), RuntimeDirError> {
    let unsafe_dir = |problem: String| RuntimeDirError::Unsafe {
        path: path.display().to_string(),
        problem,
    };
    let m = std::fs::symlink_metadata(path).map_err(|e| RuntimeDirError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    if m.file_type().is_symlink() {
        return Err(unsafe_dir("is a symbolic link".into()));
    }
    if !m.is_dir() {
        return Err(unsafe_dir("is not a directory".into()));
    }
    if m.uid() != uid() {
        return Err(unsafe_dir(format!(
            "is owned by uid {}, not by this user (uid {})",
            m.uid(),
            uid()
        )));
    }
    let mode = m.permissions().mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(unsafe_dir(format!(
            "has mode {mode:04o}, open to group or others"
        )));
    }
    Ok(())
}

/// Create `path` (mode 0700) if it does not exist, then check it ([`check_private_dir`]).
/// Its parent must exist.
pub fn private_dir(path: &Path) -> Result<(), RuntimeDirError> {
    match std::fs::DirBuilder::new().mode(0o700).create(path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => {
            return Err(RuntimeDirError::Io {
                path: path.display().to_string(),
                reason: e.to_string(),
            })
        }
    }
    check_private_dir(path)
}

/// This user's runtime directory, created and checked once per process.
pub fn path() -> Result<PathBuf, RuntimeDirError> {
    static DIR: OnceLock<Result<PathBuf, RuntimeDirError>> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = location();
        private_dir(&dir)?;
        Ok(dir)
    })
    .clone()
}

/// Open `path` (in a checked private directory) for reading and writing, creating it with
/// mode 0600; a symlink in its place is refused (`O_NOFOLLOW`), never followed.
pub fn open_private_file(path: &Path, truncate: bool) -> Result<File, RuntimeDirError> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(truncate)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path)
        .map_err(|e| RuntimeDirError::Io {
            path: path.display().to_string(),
            reason: if e.raw_os_error() == Some(libc::ELOOP) {
                "it is a symbolic link (refused)".into()
            } else {
                e.to_string()
            },
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_directory_open_to_others_or_a_symlink_is_refused_and_never_followed() {
        let base = std::env::temp_dir().join(format!("rtdir-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir(&base).unwrap();
        // Fresh: created 0700, accepted.
        let ok = base.join("ok");
        private_dir(&ok).unwrap();
        assert_eq!(
            std::fs::metadata(&ok).unwrap().permissions().mode() & 0o777,
            0o700
        );
        // Pre-created world-writable (what a squatter leaves): refused, mode named.
        let open = base.join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = private_dir(&open).unwrap_err().to_string();
        assert!(
            e.contains("mode 0777") && e.contains("another local user"),
            "{e}"
        );
        // A symlink to a directory of ours: refused, not followed.
        let link = base.join("link");
        std::os::unix::fs::symlink(&ok, &link).unwrap();
        let e = private_dir(&link).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
        // A symlink planted where a file will be opened: refused, the target untouched.
        let victim = base.join("victim");
        std::fs::write(&victim, "precious").unwrap();
        let planted = ok.join("x.lock");
        std::os::unix::fs::symlink(&victim, &planted).unwrap();
        let e = open_private_file(&planted, true).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
        std::fs::remove_dir_all(&base).unwrap();
    }
}
