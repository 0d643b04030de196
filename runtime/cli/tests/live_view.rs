//! `--foxglove`: a real WebSocket client speaking Foxglove's protocol (`foxglove.sdk.v1`:
//! advertise, subscribe, binary message data) joins a running lockstep and a running
//! real-time instance, subscribes to every channel it is offered, and checks the schemas, the
//! message counts against the run's report and one transform against the robot's final pose.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

mod support;

use support::doggy;

struct Channel {
    topic: String,
    encoding: String,
    schema_name: String,
    schema_encoding: String,
    schema: String,
}

/// The viewer's side of the protocol.
struct Viewer {
    ws: WebSocket<MaybeTlsStream<TcpStream>>,
    channels: BTreeMap<u64, Channel>,
    subscriptions: BTreeMap<u32, u64>,
    counts: BTreeMap<String, u64>,
    last: BTreeMap<String, Value>,
    /// What the server answered with an error status (a refused subscription).
    errors: Vec<String>,
    /// The topics of the first advertisement (what existed when the viewer joined).
    first_advertised: Vec<String>,
    /// Joint angles of every robot state received, by its stamp.
    states: BTreeMap<u64, Vec<f64>>,
}

impl Viewer {
    fn connect(addr: &str) -> Self {
        let mut request = format!("ws://{addr}").into_client_request().unwrap();
        request
            .headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        let (ws, response) = tungstenite::connect(request).expect("the live view accepts a client");
        assert_eq!(
            response.headers()["Sec-WebSocket-Protocol"],
            "foxglove.sdk.v1"
        );
        if let MaybeTlsStream::Plain(s) = ws.get_ref() {
            s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        }
        Self {
            ws,
            channels: BTreeMap::new(),
            subscriptions: BTreeMap::new(),
            counts: BTreeMap::new(),
            last: BTreeMap::new(),
            errors: Vec::new(),
            first_advertised: Vec::new(),
            states: BTreeMap::new(),
        }
    }

    /// Read until `until` says stop or the server closes; subscribe to every channel as it is
    /// advertised.
    fn pump(&mut self, mut until: impl FnMut(&Self) -> bool) {
        while !until(self) {
            match self.ws.read() {
                Ok(Message::Text(text)) => self.control(&text),
                Ok(Message::Binary(data)) => self.data(&data),
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => return, // closed: the run ended
            }
        }
    }

    fn control(&mut self, text: &str) {
        let v: Value = serde_json::from_str(text).unwrap();
        // Status level 2 is an error (0 info, 1 warning).
        if v["op"] == "status" && v["level"] == 2 {
            self.errors
                .push(v["message"].as_str().unwrap_or("").to_string());
        }
        if v["op"] != "advertise" {
            return;
        }
        let first = self.first_advertised.is_empty();
        let mut subscribe = Vec::new();
        for c in v["channels"].as_array().unwrap() {
            let id = c["id"].as_u64().unwrap();
            self.channels.insert(
                id,
                Channel {
                    topic: c["topic"].as_str().unwrap().into(),
                    encoding: c["encoding"].as_str().unwrap().into(),
                    schema_name: c["schemaName"].as_str().unwrap().into(),
                    schema_encoding: c["schemaEncoding"].as_str().unwrap_or("").into(),
                    schema: c["schema"].as_str().unwrap_or("").into(),
                },
            );
            if first {
                self.first_advertised
                    .push(c["topic"].as_str().unwrap().into());
            }
            let sub = self.subscriptions.len() as u32 + 1;
            self.subscriptions.insert(sub, id);
            subscribe.push(json!({"id": sub, "channelId": id}));
        }
        let msg = json!({"op": "subscribe", "subscriptions": subscribe}).to_string();
        self.ws.send(Message::Text(msg.into())).unwrap();
    }

    fn data(&mut self, data: &[u8]) {
        // opcode 1 (message data), subscription id u32, log time u64, payload.
        assert_eq!(data[0], 1, "a message-data frame");
        let sub = u32::from_le_bytes(data[1..5].try_into().unwrap());
        let topic = self.channels[&self.subscriptions[&sub]].topic.clone();
        *self.counts.entry(topic.clone()).or_default() += 1;
        if topic == "/low_state" || topic == "/robot" {
            let v: Value = serde_json::from_slice(&data[13..]).unwrap();
            if let (Some(ns), Some(q)) = (v["stamp_ns"].as_u64(), v["q"].as_array()) {
                let q = q.iter().map(|x| x.as_f64().unwrap()).collect();
                self.states.insert(ns, q);
            }
            self.last.insert(topic.clone(), v);
        }
        if topic == "/tf" {
            // Kept per first child frame: the base's frames and the legs' come in messages
            // of their own.
            let v: Value = serde_json::from_slice(&data[13..]).unwrap();
            let child = v["transforms"][0]["child_frame_id"].as_str().unwrap_or("");
            self.last.insert(format!("/tf {child}"), v);
        }
    }

    fn schema_of(&self, topic: &str) -> (&str, &str, &str) {
        let c = self
            .channels
            .values()
            .find(|c| c.topic == topic)
            .unwrap_or_else(|| panic!("{topic} advertised"));
        (&c.schema_name, &c.encoding, &c.schema_encoding)
    }
}

/// Start `doggy-rt start … --foxglove 127.0.0.1:0 --report DIR` and read, from its standard
/// error, the address the live view got.
fn start_serving(args: &[&str], report: &std::path::Path) -> (Child, String) {
    let mut child = doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--foxglove",
            "127.0.0.1:0",
            "--report",
        ])
        .arg(report)
        .args(args)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let addr = loop {
        let line = lines.next().expect("the run says where it serves").unwrap();
        if let Some(rest) = line.strip_prefix("live view on ws://") {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    // Keep draining its standard error so it never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (child, addr)
}

fn report(dir: &std::path::Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

/// What every live view must show, whatever the run.
fn check_channels(viewer: &Viewer) {
    for (topic, schema) in [
        ("/low_state", "doggy.LowState"),
        ("/joint_targets", "doggy.JointTargets"),
        ("/safety_status", "doggy.SafetyStatus"),
        ("/telemetry", "doggy.TaskTiming"),
        ("/tf", "foxglove.FrameTransforms"),
    ] {
        assert_eq!(
            viewer.schema_of(topic),
            (schema, "json", "jsonschema"),
            "{topic}"
        );
    }
}

#[test]
fn a_viewer_sees_every_channel_of_a_lockstep_run_as_the_report_counts_them() {
    let dir = tempfile::tempdir().unwrap();
    let inst = format!("live-lock-{}", std::process::id());
    let (mut child, addr) = start_serving(
        &[
            "--lockstep",
            "--duration",
            "20",
            "--instance",
            &inst,
            "--seed",
            "3",
            "--command",
            "catch",
        ],
        dir.path(),
    );
    let mut viewer = Viewer::connect(&addr);
    viewer.pump(|_| false);
    assert!(child.wait().unwrap().success());
    let r = report(dir.path());
    let sent = r["live_view"]["messages"].as_object().unwrap();
    // Every subscription was taken: a channel advertised while the viewer was joining once
    // came back "unknown" and its messages never came.
    assert_eq!(viewer.errors, Vec::<String>::new());
    for topic in [
        "/camera/image",
        "/camera/calibration",
        "/tf",
        "/low_state",
        "/target",
    ] {
        assert!(
            viewer.first_advertised.iter().any(|t| t == topic),
            "{topic} was advertised when the viewer joined: {:?}",
            viewer.first_advertised
        );
    }
    check_channels(&viewer);
    assert_eq!(
        viewer.schema_of("/target"),
        ("doggy.Target", "json", "jsonschema")
    );
    assert_eq!(
        viewer.schema_of("/camera/image"),
        ("foxglove.CompressedImage", "json", "jsonschema")
    );
    println!("sent {sent:?}\nreceived {:?}", viewer.counts);
    assert_eq!(
        r["live_view"]["dropped_queue"], 0,
        "lockstep waits for the server"
    );
    for (topic, n) in sent {
        let (got, n) = (
            viewer.counts.get(topic).copied().unwrap_or(0),
            n.as_u64().unwrap(),
        );
        // At most the last instant's few may be cut off when the run closes the connection.
        assert!(
            got <= n && got + 3 >= n,
            "{topic}: {got} of the {n} messages sent reached the viewer"
        );
    }
    assert!(viewer.counts["/low_state"] > 5_000, "{:?}", viewer.counts);
    layout_shows_what_is_served(&viewer);
    assert!(
        viewer.counts.get("/camera/image").copied().unwrap_or(0) > 100,
        "{:?}",
        viewer.counts
    );
    robot_is_drawn(&viewer);
    // The last transform world → base is where the report says the robot ended.
    let tf = &viewer.last["/tf base"]["transforms"][0];
    assert_eq!(
        (
            tf["parent_frame_id"].as_str(),
            tf["child_frame_id"].as_str()
        ),
        (Some("world"), Some("base"))
    );
    let end = r["robot"]["final_base_pos"].as_array().unwrap();
    for (axis, want) in ["x", "y", "z"].iter().zip(end) {
        let got = tf["translation"][axis].as_f64().unwrap();
        assert!(
            (got - want.as_f64().unwrap()).abs() < 1e-3,
            "{axis}: {got} vs {want}"
        );
    }
}

#[test]
fn a_viewer_joins_a_real_time_run_while_it_runs() {
    let dir = tempfile::tempdir().unwrap();
    let inst = format!("live-rt-{}", std::process::id());
    let (mut child, addr) = start_serving(
        &["--duration", "6", "--no-camera", "--instance", &inst],
        dir.path(),
    );
    let mut viewer = Viewer::connect(&addr);
    let t0 = Instant::now();
    viewer.pump(|v| {
        v.counts.get("/low_state").copied().unwrap_or(0) >= 500
            || t0.elapsed() > Duration::from_secs(20)
    });
    // Seen mid-run: the robot state streams at the PD rate.
    let state = viewer.last["/low_state"].clone();
    assert!(state["seq"].as_u64().unwrap() > 0, "{state}");
    viewer.pump(|_| false);
    assert!(child.wait().unwrap().success());
    let r = report(dir.path());
    check_channels(&viewer);
    let sent = &r["live_view"]["messages"];
    let low = sent["/low_state"].as_u64().unwrap();
    let got = viewer.counts["/low_state"];
    println!(
        "low_state: sent {low}, received {got}; dropped at the queue {}",
        r["live_view"]["dropped_queue"]
    );
    assert!(
        got <= low && got as f64 >= 0.99 * low as f64,
        "{got} of {low}"
    );
}

/// The robot in the 3-D panel: Unitree's meshes (installed by ./scripts/setup.sh) sent to the
/// viewer once as it subscribed, in frames the legs' transforms move: every mesh's frame is
/// the base or a link of the transforms, and the last transforms turn each joint by the last
/// state's angle.
fn robot_is_drawn(viewer: &Viewer) {
    assert_eq!(
        viewer.schema_of("/robot"),
        ("foxglove.SceneUpdate", "json", "jsonschema")
    );
    assert_eq!(viewer.counts.get("/robot"), Some(&1), "{:?}", viewer.counts);
    let legs = &viewer.last["/tf FL_hip"]["transforms"];
    let links: Vec<&str> = legs
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["child_frame_id"].as_str().unwrap())
        .collect();
    assert_eq!(links.len(), 12, "{links:?}");
    let entities = viewer.last["/robot"]["entities"].as_array().unwrap();
    let meshes: usize = entities
        .iter()
        .map(|e| e["models"].as_array().unwrap().len())
        .sum();
    // The converted set: a base, and hip, thigh, calf and foot on each leg.
    assert_eq!(meshes, 17, "{entities:?}");
    for e in entities {
        let frame = e["frame_id"].as_str().unwrap();
        assert!(frame == "base" || links.contains(&frame), "{frame}");
        let m = &e["models"][0];
        assert_eq!(m["media_type"], "model/stl");
        assert!(m["data"].as_str().unwrap().len() > 1000);
    }
    // Each joint turned by its angle in the state of the same instant (hinges about one axis).
    let t = &legs[0]["timestamp"];
    let ns = t["sec"].as_u64().unwrap() * 1_000_000_000 + t["nsec"].as_u64().unwrap();
    let q = &viewer.states[&ns];
    let order = [
        "FL_hip", "FL_thigh", "FL_calf", "FR_hip", "FR_thigh", "FR_calf", "RL_hip", "RL_thigh",
        "RL_calf", "RR_hip", "RR_thigh", "RR_calf",
    ];
    for t in legs.as_array().unwrap() {
        let child = t["child_frame_id"].as_str().unwrap();
        let j = order.iter().position(|n| *n == child).unwrap();
        let w = t["rotation"]["w"].as_f64().unwrap();
        let angle = 2.0 * w.clamp(-1.0, 1.0).acos();
        let want = q[j].abs();
        assert!(
            (angle - want).abs() < 1e-4,
            "{child}: turned {angle}, q {want}"
        );
    }
}

/// Every topic and field the saved layout (docs/foxglove-layout.json) plots or shows is one
/// the live view serves: the layout opens onto data, not onto empty panels.
fn layout_shows_what_is_served(viewer: &Viewer) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/foxglove-layout.json"
    );
    let layout: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut refs = Vec::new();
    for panel in layout["configById"].as_object().unwrap().values() {
        for p in panel["paths"].as_array().into_iter().flatten() {
            refs.push(p["value"].as_str().unwrap().to_string());
        }
        refs.extend(panel["topicPath"].as_str().map(String::from));
        // The 3-D panel's topics (the transforms, the robot's meshes).
        refs.extend(
            panel["topics"]
                .as_object()
                .into_iter()
                .flat_map(|t| t.keys().cloned()),
        );
        for key in ["imageTopic", "calibrationTopic"] {
            refs.extend(panel["imageMode"][key].as_str().map(String::from));
        }
    }
    assert!(refs.len() >= 10, "{refs:?}");
    for r in refs {
        let (topic, field) = r.split_once('.').unwrap_or((&r, ""));
        let c = viewer
            .channels
            .values()
            .find(|c| c.topic == topic)
            .unwrap_or_else(|| {
                panic!("the layout shows {topic}, which the live view does not serve")
            });
        let field = field.split('[').next().unwrap();
        if !field.is_empty() {
            let schema: Value = serde_json::from_str(&c.schema).unwrap();
            assert!(
                schema["properties"].get(field).is_some(),
                "the layout plots {r}: {} has no field `{field}`",
                c.schema_name
            );
        }
    }
}
