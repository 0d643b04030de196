//! Starting and stopping a child process: `doggy-rt task …` spawned without a fork, stopped
//! with SIGTERM then SIGKILL, its exit described for the log.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Instant;

use super::{ChildArgs, POLL, STOP_TIMEOUT};

pub(super) fn describe(status: ExitStatus) -> String {
    if let Some(sig) = status.signal() {
        let name = match sig {
            libc::SIGKILL => " (SIGKILL)",
            libc::SIGTERM => " (SIGTERM)",
            libc::SIGSEGV => " (SIGSEGV)",
            libc::SIGABRT => " (SIGABRT)",
            libc::SIGINT => " (SIGINT)",
            _ => "",
        };
        format!("killed by signal {sig}{name}")
    } else {
        match status.code() {
            Some(0) => "exited cleanly (status 0)".to_string(),
            Some(c) => format!("exited with status {c}"),
            None => format!("ended ({status})"),
        }
    }
}

pub(super) struct Launcher {
    pub(super) exe: PathBuf,
    pub(super) instance: String,
    pub(super) config: Option<PathBuf>,
    pub(super) policy: Option<PathBuf>,
    pub(super) args: ChildArgs,
    /// Each isolated slot's kind, as the parent's graph resolved it.
    pub(super) kinds: std::collections::BTreeMap<String, String>,
    pub(super) stats_dir: PathBuf,
}

impl Launcher {
    pub(super) fn stats_file(&self, name: &str) -> PathBuf {
        self.stats_dir.join(format!("{name}.json"))
    }

    pub(super) fn spawn(&self, name: &str) -> std::io::Result<Child> {
        let mut cmd = Command::new(&self.exe);
        cmd.arg("task")
            .arg(name)
            .arg("--instance")
            .arg(&self.instance)
            .arg("--seed")
            .arg(self.args.seed.to_string())
            .arg("--stats")
            .arg(self.stats_file(name));
        if let Some(kind) = self.kinds.get(name) {
            cmd.arg("--kind").arg(kind);
        }
        if let Some(fovy) = self.args.camera_fovy_deg {
            cmd.arg("--camera-fovy").arg(fovy.to_string());
        }
        if let Some(c) = &self.config {
            cmd.arg("--config").arg(c);
        }
        if let Some(p) = &self.policy {
            cmd.arg("--policy").arg(p);
        }
        // The child ties its life to ours itself (PR_SET_PDEATHSIG, then a check that we are
        // still its parent): no `pre_exec` hook, so std spawns with posix_spawn (vfork, shared
        // page tables) instead of fork. A fork would copy the page tables of this whole
        // mlock'ed process under its mm lock and leave every page copy-on-write, and the PD
        // thread's next writes would fault: a restart the PD loop can feel.
        // SAFETY: getpid has no preconditions.
        let parent = unsafe { libc::getpid() };
        cmd.arg("--parent-pid").arg(parent.to_string());
        cmd.stdin(Stdio::null()).process_group(0);
        cmd.spawn()
    }
}

pub(super) fn stop_child(name: &str, child: &mut Child) {
    let pid = child.id() as libc::pid_t;
    if let Ok(Some(_)) = child.try_wait() {
        return;
    }
    // SAFETY: signalling our own child, which has not been reaped (try_wait said so).
    unsafe { libc::kill(pid, libc::SIGTERM) };
    let deadline = Instant::now() + STOP_TIMEOUT;
    while Instant::now() < deadline {
        if let Ok(Some(status)) = child.try_wait() {
            tracing::info!(
                "isolated task `{name}` (pid {pid}) stopped: {}",
                describe(status)
            );
            return;
        }
        std::thread::sleep(POLL);
    }
    tracing::warn!(
        "isolated task `{name}` (pid {pid}) did not stop within {STOP_TIMEOUT:?} of SIGTERM: killing it"
    );
    let _ = child.kill();
    let _ = child.wait();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_statuses_are_described_with_the_signal() {
        assert_eq!(
            describe(ExitStatus::from_raw(9)),
            "killed by signal 9 (SIGKILL)"
        );
        assert_eq!(
            describe(ExitStatus::from_raw(1 << 8)),
            "exited with status 1"
        );
    }
}
