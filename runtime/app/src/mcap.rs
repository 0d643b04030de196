//! MCAP recording of a run: `start --record PATH.mcap` (the `mcap` task, lowest priority) and
//! `doggy-rt record` (the same task in a process of its own, beside a running instance); and
//! the live view, the same task serving Foxglove instead of writing a file: `start --foxglove
//! [ADDR]` (the `foxglove` task) and `doggy-rt view`. What is recorded and how is
//! `doggy-record`'s business; this wires it to the schedule and the command line.

use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};
use doggy_bus::{Bus, Edge};
use doggy_contract::{GroundTruth, LowState};
use doggy_graph::Graph;
use doggy_record::{foxglove::CameraMount, Destination, RecordOptions, RecordSummary, RecordTask};
use doggy_sched::realtime::{monotonic_ns, sleep_until_ns};
use doggy_sched::{StopFlag, TaskError};

use crate::config::RuntimeConfig;
use crate::kinds::{Job, RecordPlan};

/// The name of the MCAP recording's kind and schedule slot.
pub const TASK: &str = "mcap";
/// The name of the live view's kind and schedule slot.
pub const LIVE_TASK: &str = "foxglove";
/// Where the live view serves unless told otherwise: this machine only (anyone who can reach
/// the port sees the robot; pass another address to serve the lab network).
pub const LIVE_DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// The recording task of `start --record` (`plan`): its metadata names the run's backend,
/// frame transforms come from the simulator's ground truth when there is one, a lockstep run
/// is recorded losslessly (the writer is waited for); its writer thread goes on `core`.
pub(crate) fn job(
    plan: RecordPlan,
    slot: &str,
    cfg: &RuntimeConfig,
    core: usize,
    graph: &Graph,
) -> Job {
    let RecordPlan {
        to,
        backend,
        truth,
        lockstep,
    } = plan;
    let mut metadata = BTreeMap::new();
    metadata.insert("backend".into(), backend.to_string());
    metadata.insert(
        "clock".into(),
        if lockstep {
            "virtual"
        } else {
            "CLOCK_MONOTONIC"
        }
        .to_string(),
    );
    let options = RecordOptions {
        config: cfg.record.clone(),
        tf_source: if truth {
            doggy_record::TransformSource::GroundTruth
        } else {
            doggy_record::TransformSource::LowState
        },
        mount: CameraMount::builtin(),
        lossless: lockstep,
        core: Some(core),
        metadata,
        extra: extra_topics(graph, slot),
        robot: crate::viewer::robot_model(cfg),
    };
    Box::new(move |ports| {
        let task = open(ports, &to, &options).map_err(|e| TaskError::new(e.to_string()))?;
        Ok(Box::new(task) as Box<dyn crate::wiring::UserTask>)
    })
}

/// The recording task for `to`; a live view says where it serves.
fn open(ports: &doggy_bus::Ports, to: &Destination, options: &RecordOptions) -> Result<RecordTask> {
    match to {
        Destination::File(path) => RecordTask::new(ports, path, options)
            .with_context(|| format!("--record {}", path.display())),
        Destination::Live(addr) => {
            let task = RecordTask::live(ports, *addr, options)
                .with_context(|| format!("--foxglove {addr}"))?;
            eprintln!(
                "live view on {} (Foxglove: Open connection → Foxglove WebSocket; layout docs/foxglove-layout.json)",
                task.destination()
            );
            Ok(task)
        }
    }
}

/// Edges of `graph` that the recorder's own ports do not read — a user filter's output, a
/// rewired state — of a type it can record: each becomes a channel of its own.
fn extra_topics(graph: &Graph, slot: &str) -> Vec<(Edge, &'static str)> {
    let own: Vec<&str> = match graph.task(slot) {
        Some(t) => t.inputs.iter().map(|(_, topic)| topic.as_str()).collect(),
        None => RecordTask::PORTS.inputs.iter().map(|p| p.name).collect(),
    };
    graph
        .edges
        .iter()
        .filter(|e| !own.contains(&e.topic.as_str()) && doggy_record::recordable(e.type_name))
        .map(|e| (graph.bus_edge(&e.topic), e.type_name))
        .collect()
}

/// The recorder in `slot` taps every extra edge ([`extra_topics`]): one subscriber beyond
/// the graph's readers. Refuse, before anything starts, an edge with no room left for it.
pub(crate) fn check_taps(graph: &Graph, slot: &str) -> Result<()> {
    for (edge, _) in extra_topics(graph, slot) {
        let readers = graph.edge(&edge.topic).map_or(0, |e| e.readers.len());
        if readers >= edge.options.max_subscribers {
            let flag = if slot == LIVE_TASK {
                "--foxglove"
            } else {
                "--record"
            };
            bail!(
                "{flag}: topic `{}` has {readers} readers, all its max_subscribers, and the {slot} task needs one more: raise [graph.edges.{}] max_subscribers",
                edge.topic,
                edge.topic
            );
        }
    }
    Ok(())
}

/// Topics of a running `instance` beyond the recorder's own ports (a user task's output),
/// of a type it can record.
fn found_topics(instance: &str) -> Result<Vec<(Edge, &'static str)>> {
    let own: Vec<&str> = RecordTask::PORTS.inputs.iter().map(|p| p.name).collect();
    Ok(doggy_bus::topics(instance)?
        .into_iter()
        .filter(|(topic, _)| !own.contains(&topic.as_str()))
        .filter_map(|(topic, type_name)| doggy_record::tap_edge(&topic, &type_name))
        .collect())
}

/// One line for the terminal after a run.
pub fn summary_line(s: &RecordSummary) -> String {
    let messages: u64 = s.messages.values().sum();
    let lost = s.total_lost();
    let what = if s.path.starts_with("ws://") {
        format!(
            "served {messages} messages ({} images) on {}",
            s.images, s.path
        )
    } else {
        format!(
            "recorded {messages} messages ({} images) to {} ({:.1} MB)",
            s.images,
            s.path,
            s.bytes as f64 / 1e6
        )
    };
    format!(
        "{what}; lost {lost}{}",
        if lost == 0 {
            String::new()
        } else {
            format!(
                " ({} before the recorder, {} at its queue)",
                s.lost_upstream.values().sum::<u64>(),
                s.dropped_queue
            )
        }
    )
}

/// `doggy-rt record` (to a file) and `doggy-rt view` (live): record `instance` to `to` until
/// `duration_s` (or Ctrl-C, or the instance going quiet for 2 s).
pub fn record(
    instance: &str,
    to: &Destination,
    duration_s: Option<f64>,
    config: &RuntimeConfig,
    stop: &StopFlag,
) -> Result<RecordSummary> {
    if let Some(d) = duration_s {
        // A day at most: longer is not a duration a clock can count to without wrapping.
        if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
            bail!("--duration must be in (0, 86400] seconds, got {d}");
        }
    }
    // Ground truth or not decides where the frame transforms come from: look before
    // recording.
    let bus = Bus::open(instance).with_context(|| format!("instance `{instance}`"))?;
    let mut states = bus.subscriber::<LowState>()?;
    let mut truth = bus.subscriber::<GroundTruth>()?;
    let mut s = LowState::default();
    let mut g = GroundTruth::default();
    let mut has_truth = false;
    doggy_tools::attach::wait_for(instance, Some(stop), || {
        has_truth |= truth.latest_into(&mut g)?;
        let up = states.latest_into(&mut s)?;
        has_truth |= up && truth.latest_into(&mut g)?;
        Ok(up)
    })?;
    drop((states, truth));
    let slot = config.schedule.get(TASK);
    let rate_hz = slot.map_or(25.0, |t| t.rate_hz);
    let mut metadata = BTreeMap::new();
    metadata.insert("clock".into(), "CLOCK_MONOTONIC".to_string());
    metadata.insert("recorded_by".into(), "doggy-rt record".to_string());
    let options = RecordOptions {
        config: config.record.clone(),
        tf_source: if has_truth {
            doggy_record::TransformSource::GroundTruth
        } else {
            doggy_record::TransformSource::LowState
        },
        mount: CameraMount::builtin(),
        lossless: false,
        core: None,
        metadata,
        // Outside a run there is no graph to ask: what the instance has on the bus.
        extra: found_topics(instance)?,
        robot: crate::viewer::robot_model(config),
    };
    let mut task = open(&doggy_bus::Ports::open(instance)?, to, &options)?;
    let mut quiet = bus.subscriber::<LowState>()?;
    let period = (1e9 / rate_hz) as u64;
    let start = monotonic_ns();
    let end = duration_s.map(|d| start + (d * 1e9) as u64);
    let mut next = start;
    let mut last_state = start;
    let mut said_quiet = false;
    let mut scratch = LowState::default();
    let mut progress = crate::progress::Progress::new(duration_s, "recording");
    while !stop.is_raised() && end.is_none_or(|e| next < e) {
        sleep_until_ns(next);
        next += period;
        task.drain_all()?;
        let now = monotonic_ns();
        if quiet.latest_into(&mut scratch)? {
            last_state = now;
            said_quiet = false;
        } else if now - last_state > 2_000_000_000 {
            // A fault (a lost robot state stops LowState) is when a recording matters most:
            // only a runtime that is gone ends it.
            if doggy_bus::instance_lock::holder_pid(instance).is_none() {
                eprintln!("doggy-rt record: instance `{instance}` has stopped (its runtime is gone); stopping");
                break;
            }
            if !said_quiet {
                eprintln!("doggy-rt record: no LowState from instance `{instance}` for 2 s (a fault?); its runtime still runs: recording on");
                said_quiet = true;
            }
        }
        progress.set((now - start) as f64 * 1e-9);
    }
    progress.finish();
    Ok(task.finish_recording()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use doggy_bus::{PortDecl, TaskPorts};
    use doggy_contract::{topic, Target};
    use doggy_graph::{GraphConfig, TaskNode};

    const WRITER: TaskPorts = TaskPorts {
        inputs: &[],
        outputs: &[PortDecl::of::<Target>(topic::TARGET)],
    };
    const READER: TaskPorts = TaskPorts {
        inputs: &[PortDecl::of::<Target>(topic::TARGET)],
        outputs: &[],
    };

    /// A writer of `target_raw` and `readers` tasks reading it, beside the recorder.
    fn graph(readers: usize, edge: &str) -> Graph {
        let mut nodes = vec![
            TaskNode::new(TASK, "mcap", RecordTask::PORTS),
            TaskNode::new("filter", "filter", WRITER),
        ];
        let mut text = String::from("[tasks.filter.outputs]\ntarget = \"target_raw\"\n");
        for i in 0..readers {
            let name = format!("reader{i}");
            text += &format!("[tasks.{name}.inputs]\ntarget = \"target_raw\"\n");
            nodes.push(TaskNode::new(&name, "reader", READER));
        }
        text += edge;
        let config: GraphConfig = toml::from_str(&text).expect("graph config");
        Graph::resolve(&config, &nodes).expect("graph")
    }

    #[test]
    fn an_extra_edge_is_tapped_only_with_room_for_one_more_subscriber() {
        let max = <doggy_contract::Target as doggy_bus::Message>::SIZING.max_subscribers;
        let g = graph(max - 1, "");
        assert_eq!(
            extra_topics(&g, TASK)
                .iter()
                .map(|(e, t)| (e.topic.as_str(), *t))
                .collect::<Vec<_>>(),
            [("target_raw", "doggy::Target")]
        );
        check_taps(&g, TASK).expect("room for the tap");
        let e = check_taps(&graph(max, ""), TASK).unwrap_err().to_string();
        assert!(
            e.contains("`target_raw`") && e.contains("max_subscribers"),
            "{e}"
        );
        let enlarged = format!("[edges.target_raw]\nmax_subscribers = {}\n", max + 1);
        check_taps(&graph(max, &enlarged), TASK).expect("enlarged");
    }
}
