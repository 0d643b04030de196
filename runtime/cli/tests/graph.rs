//! The task graph as data: `doggy-rt graph` prints what runs, and a task is added to a run by
//! configuration alone (the example `target_filter` kind between perception and the policy),
//! with the wiring checked before anything starts.

use std::process::Command;

mod support;

use doggy_app::config::{RuntimeConfig, DEFAULT_CONFIG};
use doggy_app::kinds::Registry;
use doggy_app::run::{self, Backend, PerceptionMode, StartOptions};

fn example() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/examples/target-filter.toml")
}

fn graph(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_doggy-rt"))
        .arg("graph")
        .args(args)
        .output()
        .expect("doggy-rt runs")
}

#[test]
fn the_default_graph_is_printed_with_every_task_and_topic() {
    let out = graph(&[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for line in [
        "pd.low_state -> low_state -> policy.low_state",
        "policy.joint_targets -> joint_targets -> pd.joint_targets",
        "camera.camera_frame -> camera_frame -> perception.camera_frame",
        "perception.target -> target -> policy.target, monitor.target",
        "(outside the run) -> safety_reset -> pd.safety_reset",
        "task policy (kind stand)",
    ] {
        assert!(text.contains(line), "missing `{line}` in:\n{text}");
    }
    // The slot's kind follows the options, as `start` chooses it.
    let gru =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../policies/doggybot_gru.toml");
    let truth = graph(&["--perception", "truth", "--policy", gru.to_str().unwrap()]);
    let truth_text = String::from_utf8_lossy(&truth.stdout);
    assert!(
        truth_text.contains("task perception (kind truth_perception)"),
        "{truth_text}"
    );
    assert!(!truth_text.contains("task camera"), "{truth_text}");
    let dot = graph(&["--format", "dot"]);
    let dot = String::from_utf8_lossy(&dot.stdout);
    assert!(
        dot.starts_with("digraph") && dot.contains("\"pd\" -> \"topic:low_state\""),
        "{dot}"
    );
    let mermaid = graph(&["--format", "mermaid"]);
    let mermaid = String::from_utf8_lossy(&mermaid.stdout);
    assert!(
        mermaid.starts_with("flowchart LR") && mermaid.contains("topic_target --> policy"),
        "{mermaid}"
    );
}

#[test]
fn a_filter_task_added_by_config_sits_between_perception_and_the_policy() {
    let config = RuntimeConfig::load(&example()).unwrap();
    let printed = graph(&["--config", example().to_str().unwrap()]);
    let printed = String::from_utf8_lossy(&printed.stdout);
    assert!(
        printed.contains("perception.target -> target_raw -> target_filter.raw")
            && printed.contains("target_filter.target -> target -> policy.target"),
        "{printed}"
    );
    let instance = format!("graphtest-filter-{}", std::process::id());
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("filter.mcap");
    let opts = StartOptions {
        backend: Backend::Mujoco,
        config,
        config_source: example().display().to_string(),
        duration_s: Some(3.0),
        lockstep: true,
        seed: 1,
        no_camera: false,
        instance: instance.clone(),
        report_dir: None,
        record: Some(mcap.clone()),
        record_video: None,
        foxglove: None,
        policy: None,
        perception: PerceptionMode::Camera,
        command: None,
        kinds: Registry::builtin(),
    };
    let outcome = run::start(&opts, &doggy_sched::StopFlag::new()).unwrap();
    let trace = |topic: &str| {
        outcome
            .traces
            .iter()
            .find(|(t, _)| t == topic)
            .map(|(_, t)| *t)
            .unwrap_or_else(|| panic!("no trace of `{topic}`: {:?}", outcome.traces))
    };
    let (raw, filtered) = (trace("target_raw"), trace("target"));
    assert!(
        raw.sent >= 80,
        "perception published {} targets in 3 s",
        raw.sent
    );
    assert_eq!(filtered.sent, raw.sent, "every raw target is republished");
    assert_ne!(filtered.hash, raw.hash, "the filter changed the positions");
    // The policy and the monitor read the filter's output; the filter reads perception's.
    let received = |topic: &str, owner: &str| {
        outcome
            .latencies
            .iter()
            .find(|l| l.service == format!("{instance}/{topic}") && l.owner == owner)
            .map_or(0, |l| l.histogram.len())
    };
    assert!(received("target_raw", "target_filter") >= raw.sent - 1);
    assert!(received("target", "policy") > 0);
    assert!(received("target", "monitor") > 0);
    assert_eq!(received("target_raw", "policy"), 0);
    // The filter's slot ran at its rate like any task.
    let ticks = outcome
        .stats
        .task("target_filter")
        .expect("scheduled")
        .ticks;
    assert_eq!(ticks, 90, "30 Hz for 3 s");
    // The recording has both: the filter's output where the contract topic's channel is, and
    // the topic the config made up on a channel of its own, every sample of each.
    let rec = outcome.record.expect("--record summary");
    assert_eq!(rec.messages["/target"], filtered.sent, "{:?}", rec.messages);
    assert_eq!(rec.messages["/target_raw"], raw.sent, "{:?}", rec.messages);
    let recording = doggy_record::read::Recording::open(&mcap).unwrap();
    let recorded: Vec<doggy_contract::Target> = recording.messages("/target_raw").unwrap();
    assert_eq!(recorded.len() as u64, raw.sent);
}

#[test]
fn bad_wiring_is_refused_before_anything_starts_with_the_port_named() {
    let cases: [(&str, &[&str]); 5] = [
        (
            "[graph.tasks.policy.inputs]\ntarget = \"target_filtered\"\n",
            &["policy.target reads topic `target_filtered`, which no task writes"],
        ),
        (
            "[graph.tasks.perception.outputs]\ntarget = \"low_state\"\n",
            &["topic `low_state` would carry two types", "doggy::Target"],
        ),
        (
            "[graph.tasks.policy.inputs]\ntraget = \"target\"\n",
            &["kind `stand` has no input port `traget`", "low_state, target"],
        ),
        (
            "[schedule.smoother]\nrate_hz = 30\ncore = 0\npriority = 1\n[graph.tasks.smoother]\nkind = \"kalman\"\n",
            &["kind = \"kalman\" is not a task kind", "target_filter"],
        ),
        (
            "[schedule.extra]\nrate_hz = 30\ncore = 0\npriority = 1\n[graph.tasks.extra]\nkind = \"target_filter\"\ninputs = { raw = \"target\" }\n",
            &["topic `target` has 2 writers", "perception.target, extra.target"],
        ),
    ];
    for (text, expected) in cases {
        let file = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(file.path(), text).unwrap();
        let out = graph(&["--config", file.path().to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "accepted:\n{text}");
        for e in expected {
            assert!(err.contains(e), "for\n{text}\nexpected `{e}` in: {err}");
        }
    }
}

/// The built-in graph is data: every slot `default.toml` schedules names its kind there, and
/// `doggy-rt graph` prints exactly those kinds.
#[test]
fn the_built_in_graph_is_the_one_default_toml_states() {
    let text = String::from_utf8_lossy(&graph(&[]).stdout).into_owned();
    let defaults: toml::Table = toml::from_str(DEFAULT_CONFIG).unwrap();
    let kinds = defaults["graph"]["tasks"].as_table().unwrap();
    let mut printed = 0;
    for (slot, entry) in defaults["schedule"].as_table().unwrap() {
        let kind = kinds
            .get(slot)
            .and_then(|k| k.get("kind"))
            .and_then(|k| k.as_str())
            .unwrap_or_else(|| panic!("default.toml names no kind for slot `{slot}`"));
        let enabled = entry.get("enabled").and_then(|e| e.as_bool()) != Some(false);
        let line = format!("task {slot} (kind {kind})");
        // `command` runs only with commands to send.
        if enabled && slot != "command" {
            assert!(text.contains(&line), "missing `{line}` in:\n{text}");
            printed += 1;
        } else {
            assert!(
                !text.contains(&format!("task {slot} ")),
                "{slot} is off:\n{text}"
            );
        }
    }
    assert_eq!(
        printed,
        text.lines().filter(|l| l.starts_with("task ")).count()
    );
}

/// A config moves a slot to another kind: truth perception in the perception slot, without
/// `--perception truth`. The graph shows it (and drops the camera, which only the detector
/// reads), and a lockstep run feeds the policy from it.
#[test]
fn a_config_moves_the_perception_slot_to_truth_perception() {
    let file = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(
        file.path(),
        "[graph.tasks.perception]\nkind = \"truth_perception\"\n",
    )
    .unwrap();
    let cfg = file.path().to_str().unwrap();
    let text = String::from_utf8_lossy(&graph(&["--config", cfg]).stdout).into_owned();
    assert!(
        text.contains("task perception (kind truth_perception)"),
        "{text}"
    );
    assert!(!text.contains("task camera"), "{text}");
    let instance = format!("graph-moved-{}", std::process::id());
    let report = support::lockstep(&instance, "2", &["--config", cfg, "--command", "catch"]);
    let targets = report["services"]["target"]["sent"].as_u64().unwrap_or(0);
    // 30 Hz for 2 s, once the modelled camera latency has passed and the ball is in view.
    assert!(targets > 30, "{targets} targets: {}", report["services"]);
    assert!(
        report["tasks"].get("camera").is_none(),
        "{}",
        report["tasks"]
    );
}
