//! One runtime per instance name, whatever the environment (issue 23): a second `start` of a
//! running instance from a shell with another `$TMPDIR` and another working directory — one
//! holding an iceoryx2 config file that points elsewhere — is refused naming the first one's
//! pid, and the tools run from that shell still find the running instance.

use std::process::Stdio;
use std::time::Duration;

mod support;
use support::{doggy, wait_until_up_with};

/// A shell unlike the test's: its own `$TMPDIR` and working directory, the latter with the
/// `config/iceoryx2.toml` iceoryx2 would read by default, naming another root.
fn other_shell(dir: &std::path::Path, name: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let tmp = dir.join(format!("{name}-tmp"));
    let cwd = dir.join(format!("{name}-cwd"));
    std::fs::create_dir_all(&tmp).unwrap();
    std::fs::create_dir_all(cwd.join("config")).unwrap();
    std::fs::write(
        cwd.join("config/iceoryx2.toml"),
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"elsewhere_\"\n",
            dir.join(format!("{name}-iox")).display()
        ),
    )
    .unwrap();
    (tmp, cwd)
}

#[test]
fn a_second_start_from_another_tmpdir_and_directory_is_refused_and_tools_still_attach() {
    let dir = tempfile::tempdir().unwrap();
    let inst = format!("one-{}", std::process::id());
    let (tmp_a, cwd_a) = other_shell(dir.path(), "a");
    let (tmp_b, cwd_b) = other_shell(dir.path(), "b");
    let mut first = doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--no-camera",
            "--duration",
            "20",
            "--instance",
            &inst,
        ])
        .env("TMPDIR", &tmp_a)
        .current_dir(&cwd_a)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Up when a tool run from the other shell can command it.
    wait_until_up_with(&inst, Duration::from_secs(30), || {
        let mut c = doggy();
        c.env("TMPDIR", &tmp_b).current_dir(&cwd_b);
        c
    });
    let second = doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--no-camera",
            "--duration",
            "2",
            "--instance",
            &inst,
        ])
        .env("TMPDIR", &tmp_b)
        .current_dir(&cwd_b)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&second.stderr).to_string();
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(first.id() as i32, libc::SIGTERM) };
    let _ = first.wait();
    assert!(!second.status.success(), "the second start ran: {said}");
    assert!(
        said.contains("already in use") && said.contains(&format!("pid {}", first.id())),
        "{said}"
    );
    assert!(
        !dir.path().join("b-iox").exists(),
        "a config file in the working directory moved the bus"
    );
}
