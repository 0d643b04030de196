//! report.html opens in headless Chromium with every histogram and series drawn; report.json
//! has the hop and end-to-end figures; `doggy-rt report` re-renders and compares saved runs.
//!
//! Needs Debian's `chromium` (scripts/setup.sh installs it); without it this test fails and
//! says so.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_doggy-rt"))
}

fn policy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../policies/doggybot_gru.toml")
}

/// The page as Chromium has it after `load` (scripts run), from a fresh profile.
fn dump_dom(page: &Path) -> String {
    let profile = tempfile::tempdir().unwrap();
    let out = Command::new("chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg("--dump-dom")
        .arg(format!("file://{}", page.display()))
        .output()
        .expect("chromium runs (install it with scripts/setup.sh)");
    assert!(
        out.status.success(),
        "chromium: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// (id, kind, bars, lines) of every plot div in the dumped DOM.
fn plots(dom: &str) -> Vec<(String, String, u64, u64)> {
    let attr = |tag: &str, name: &str| -> Option<String> {
        let key = format!("{name}=\"");
        let start = tag.find(&key)? + key.len();
        Some(tag[start..].split('"').next()?.to_string())
    };
    dom.split("<div ")
        .skip(1)
        .filter_map(|rest| {
            let tag = &rest[..rest.find('>')?];
            if attr(tag, "class")? != "plot" {
                return None;
            }
            Some((
                attr(tag, "id")?,
                attr(tag, "data-kind")?,
                attr(tag, "data-bars")?.parse().ok()?,
                attr(tag, "data-lines")?.parse().ok()?,
            ))
        })
        .collect()
}

#[test]
fn report_html_draws_every_histogram_in_chromium() {
    let dir = tempfile::tempdir().unwrap();
    let out = bin()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--duration",
            "4",
            "--policy",
        ])
        .arg(policy())
        .args([
            "--instance",
            &format!("htmltest-{}", std::process::id()),
            "--report",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // report.json: the hops and the end-to-end chain.
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap())
            .unwrap();
    for hop in ["low_state", "joint_targets", "target", "camera_frame"] {
        for q in ["p50", "p99", "p999", "max"] {
            let v = &json["hops"][hop]["latency_us"][q];
            assert!(
                v.as_f64().is_some_and(|v| v > 0.0),
                "hops.{hop}.latency_us.{q} = {v}"
            );
        }
    }
    for part in ["total", "processing"] {
        for q in ["p50", "p99", "p999", "max"] {
            let v = &json["end_to_end_us"][part][q];
            assert!(
                v.as_f64().is_some_and(|v| v > 0.0),
                "end_to_end_us.{part}.{q} = {v}"
            );
        }
    }
    let total = json["end_to_end_us"]["total"]["p50"].as_f64().unwrap();
    let min_camera_ms = json["end_to_end_us"]["camera_latency_ms"]["min"]
        .as_f64()
        .unwrap();
    assert!(
        total >= min_camera_ms * 1e3,
        "capture → torque ({total} µs) includes the modelled camera latency"
    );
    assert!(dir.path().join("latency.hlog").is_file());
    // Soak figures: RSS sampled during the run, the PD schedule on its grid.
    assert!(
        json["memory"]["samples"].as_u64().unwrap() >= 3,
        "{}",
        json["memory"]
    );
    assert!(json["memory"]["max_kb"].as_u64().unwrap() > 0);
    let drift = &json["drift"]["pd"];
    assert_eq!(drift["release_offset_max_ns"], 0, "{drift}");
    assert!(
        drift["first_window"]["ticks"].as_u64().unwrap() >= 400,
        "{drift}"
    );
    assert!(
        drift["last_window"]["ticks"].as_u64().unwrap() >= 400,
        "{drift}"
    );

    // report.html: every histogram drawn with bars, every series with a line.
    let dom = dump_dom(&dir.path().join("report.html"));
    let plots = plots(&dom);
    let ids: Vec<&str> = plots.iter().map(|p| p.0.as_str()).collect();
    let mut wanted = vec![
        "hist-hop-low_state-policy",
        "hist-hop-joint_targets-pd",
        "hist-hop-target-policy",
        "hist-hop-camera_frame-perception",
        "hist-e2e-total",
        "hist-e2e-processing",
        "series-rss",
    ];
    let tasks = ["pd", "policy", "perception", "camera", "monitor"];
    let per_task: Vec<String> = tasks
        .iter()
        .flat_map(|t| {
            [
                format!("hist-task-{t}-wakeup_latency"),
                format!("hist-task-{t}-exec_time"),
                format!("series-task-{t}-wakeup"),
            ]
        })
        .collect();
    wanted.extend(per_task.iter().map(String::as_str));
    for id in wanted {
        assert!(
            ids.contains(&id),
            "{id} missing from report.html; plots: {ids:?}"
        );
    }
    for (id, kind, bars, lines) in &plots {
        match kind.as_str() {
            "histogram" => assert!(*bars >= 1, "{id}: no bar drawn"),
            "series" => assert!(*lines >= 1, "{id}: no line drawn"),
            other => panic!("{id}: unknown plot kind {other}"),
        }
    }

    // Re-rendered from the saved files alone: the same page.
    let first = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    std::fs::remove_file(dir.path().join("report.html")).unwrap();
    let again = bin().arg("report").arg(dir.path()).output().unwrap();
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert!(String::from_utf8_lossy(&again.stdout).contains("hop low_state"));
    assert_eq!(
        std::fs::read_to_string(dir.path().join("report.html")).unwrap(),
        first
    );

    // Two runs side by side (here a run with itself: every ratio is 1).
    let cmp = bin()
        .arg("report")
        .arg(dir.path())
        .arg(dir.path())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&cmp.stdout);
    assert!(cmp.status.success() && text.contains("B/A"), "{text}");
    assert!(
        text.contains("pd wakeup p99") && text.contains(" 1.00"),
        "{text}"
    );
}

#[test]
fn report_of_a_directory_without_a_report_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let out = bin().arg("report").arg(dir.path()).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("report.json") && err.contains("report directory"),
        "{err}"
    );
}
