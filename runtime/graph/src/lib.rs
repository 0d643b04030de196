//! The task graph of doggy-rt as data.
//!
//! Every task kind declares its typed ports ([`TaskPorts`]); a run's graph is the list of its
//! tasks (name and kind) plus the `[graph]` section of the configuration, which may wire any
//! port to another topic and size any edge. [`Graph::resolve`] checks it — every port on a
//! topic of its own type, every input of a topic the config made up with a writer, one
//! writer per topic (`command` and `telemetry` take several), no more readers than the edge
//! admits subscribers — and the result is what the runtime connects
//! ([`Graph::ports`]), what `doggy-rt graph` prints ([`Graph::render`]) and what
//! `docs/architecture.md` shows. Unwired, a port is on the topic of its own name: the
//! built-in graph states only each slot's kind. An edge is sized as its payload type says
//! ([`doggy_contract::Message::SIZING`]); `[graph.edges]` may enlarge that, never shrink
//! it (tools attach with the built-in sizing).
//!
//! ```
//! use doggy_bus::{PortDecl, TaskPorts};
//! use doggy_contract::{topic, LowState, Target, JointTargets};
//! use doggy_graph::{Format, Graph, GraphConfig, TaskNode};
//!
//! const POLICY: TaskPorts = TaskPorts {
//!     inputs: &[PortDecl::of::<LowState>(topic::LOW_STATE), PortDecl::of::<Target>(topic::TARGET)],
//!     outputs: &[PortDecl::of::<JointTargets>(topic::JOINT_TARGETS)],
//! };
//! const PD: TaskPorts = TaskPorts {
//!     inputs: &[PortDecl::of::<JointTargets>(topic::JOINT_TARGETS)],
//!     outputs: &[PortDecl::of::<LowState>(topic::LOW_STATE)],
//! };
//! const DETECTOR: TaskPorts = TaskPorts {
//!     inputs: &[],
//!     outputs: &[PortDecl::of::<Target>(topic::TARGET)],
//! };
//! let tasks = [
//!     TaskNode::new("pd", "pd", PD),
//!     TaskNode::new("policy", "learned_policy", POLICY),
//!     TaskNode::new("perception", "hsv_detector", DETECTOR),
//! ];
//! let graph = Graph::resolve(&GraphConfig::default(), &tasks).unwrap();
//! assert_eq!(graph.edge("target").unwrap().writers, [("perception".to_string(), "target")]);
//! assert!(graph.render(Format::Text).contains("perception.target -> target -> policy.target"));
//! ```

use std::collections::BTreeMap;
use std::fmt::Write as _;

use doggy_bus::{BusError, Direction, Edge, PortDecl, Ports, Sizing, TaskPorts};
use serde::Deserialize;

/// The `[graph]` section of the configuration: rewiring and sizing on top of the built-in
/// graph (ports on the topics of their own names, built-in sizing).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphConfig {
    /// Per task (by schedule slot name): its kind and its ports' topics.
    #[serde(default)]
    pub tasks: BTreeMap<String, TaskWiring>,
    /// Per topic: sizing that replaces the built-in one, field by field.
    #[serde(default)]
    pub edges: BTreeMap<String, EdgeSizing>,
}

/// `[graph.tasks.<name>]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskWiring {
    /// The task kind (the code that runs); built-in slots have a default kind.
    pub kind: Option<String>,
    /// Input port → topic.
    #[serde(default)]
    pub inputs: BTreeMap<String, String>,
    /// Output port → topic.
    #[serde(default)]
    pub outputs: BTreeMap<String, String>,
    /// Settings of the kind, handed to its builder as they are.
    #[serde(default)]
    pub params: toml::Table,
}

/// `[graph.edges.<topic>]`: any field left out keeps the built-in value.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdgeSizing {
    /// Samples a subscriber holds unread.
    pub subscriber_buffer: Option<usize>,
    /// Samples a late subscriber receives.
    pub history: Option<usize>,
    /// Publishers at once.
    pub max_publishers: Option<usize>,
    /// Subscribers at once.
    pub max_subscribers: Option<usize>,
    /// Samples a publisher holds loaned.
    pub max_loaned: Option<usize>,
    /// Samples a subscriber holds received.
    pub max_borrowed: Option<usize>,
}

impl EdgeSizing {
    fn apply(&self, mut o: Sizing) -> Sizing {
        o.subscriber_buffer = self.subscriber_buffer.unwrap_or(o.subscriber_buffer);
        o.history = self.history.unwrap_or(o.history);
        o.max_publishers = self.max_publishers.unwrap_or(o.max_publishers);
        o.max_subscribers = self.max_subscribers.unwrap_or(o.max_subscribers);
        o.max_loaned = self.max_loaned.unwrap_or(o.max_loaned);
        o.max_borrowed = self.max_borrowed.unwrap_or(o.max_borrowed);
        o
    }
}

/// One task of a run, before wiring: its slot name, its kind and the kind's ports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TaskNode {
    /// Schedule slot name.
    pub name: String,
    /// Kind.
    pub kind: String,
    /// The kind's declared ports.
    pub ports: TaskPorts,
}

impl TaskNode {
    /// A task `name` of `kind` with `ports`.
    pub fn new(name: &str, kind: &str, ports: TaskPorts) -> Self {
        Self {
            name: name.to_string(),
            kind: kind.to_string(),
            ports,
        }
    }
}

/// A task of the resolved graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GraphTask {
    /// Schedule slot name.
    pub name: String,
    /// Kind.
    pub kind: String,
    /// The kind's declared ports.
    pub ports: TaskPorts,
    /// Each input port and its topic, in declaration order.
    pub inputs: Vec<(PortDecl, String)>,
    /// Each output port and its topic, in declaration order.
    pub outputs: Vec<(PortDecl, String)>,
}

/// An edge (topic) of the resolved graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GraphEdge {
    /// Topic.
    pub topic: String,
    /// Contract type name it carries.
    pub type_name: &'static str,
    /// Service sizing.
    pub options: Sizing,
    /// (task, port) of every writer.
    pub writers: Vec<(String, &'static str)>,
    /// (task, port) of every reader.
    pub readers: Vec<(String, &'static str)>,
}

/// Why a graph is refused. Each names the task, port and topic involved.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GraphError {
    /// `[graph.tasks.X]` for a task that does not run.
    #[error("[graph.tasks.{0}]: no task `{0}` runs (enable its [schedule.{0}] slot, or remove the section)")]
    UnknownTask(String),
    /// A wiring names a port the kind does not have.
    #[error("[graph.tasks.{task}] {direction}s.{port}: kind `{kind}` has no {direction} port `{port}` (it has: {known})")]
    UnknownPort {
        /// Task.
        task: String,
        /// Its kind.
        kind: String,
        /// "input" or "output".
        direction: &'static str,
        /// The port named.
        port: String,
        /// The ports it has.
        known: String,
    },
    /// Two ports of different types on one topic.
    #[error("topic `{topic}` would carry two types: {first} ({first_type}) and {second} ({second_type})")]
    TypeMismatch {
        /// Topic.
        topic: String,
        /// First task.port seen.
        first: String,
        /// Its type.
        first_type: &'static str,
        /// The conflicting task.port.
        second: String,
        /// Its type.
        second_type: &'static str,
    },
    /// An input on a topic of the `[graph]` section's own that nobody writes.
    #[error(
        "{task}.{port} reads topic `{topic}`, which no task writes (a typo in [graph.tasks]?)"
    )]
    NoWriter {
        /// Task.
        task: String,
        /// Port.
        port: &'static str,
        /// Topic.
        topic: String,
    },
    /// More writers than the edge admits (two perceptions both publishing `target`, say).
    #[error(
        "topic `{topic}` has {writers} writers ({names}) but admits {max}: rewire one of them"
    )]
    TooManyWriters {
        /// Topic.
        topic: String,
        /// Writer count.
        writers: usize,
        /// task.port of each.
        names: String,
        /// Its `max_publishers`.
        max: usize,
    },
    /// More in-graph readers than the edge admits subscribers; iceoryx2 would refuse the
    /// last one at start-up, after the backend had opened.
    #[error(
        "topic `{topic}` has {readers} readers in the graph ({names}) but admits {max} subscribers: raise [graph.edges.{topic}] max_subscribers"
    )]
    TooManyReaders {
        /// Topic.
        topic: String,
        /// Reader count.
        readers: usize,
        /// task.port of each.
        names: String,
        /// Its `max_subscribers`.
        max: usize,
    },
    /// A topic name iceoryx2 cannot carry.
    #[error("topic `{0}`: use letters, digits, '_' and '-'")]
    BadTopic(String),
    /// Two ports of one side of a kind with the same name.
    #[error("kind `{kind}` declares {direction} port `{port}` twice")]
    DuplicatePort {
        /// Kind.
        kind: String,
        /// "input" or "output".
        direction: &'static str,
        /// Port.
        port: &'static str,
    },
    /// `[graph.edges.X]` for a topic no task of the run uses.
    #[error("[graph.edges.{0}]: no task of this run reads or writes topic `{0}`")]
    UnknownEdge(String),
    /// `[graph.edges.X]` smaller than the built-in sizing: a tool attaching with the built-in
    /// sizing (`top`, `command`, the isolation supervisor) would be refused.
    #[error("[graph.edges.{topic}] {field} = {value} is below the built-in {builtin}: edges may only be enlarged")]
    EdgeTooSmall {
        /// Topic.
        topic: String,
        /// Field.
        field: &'static str,
        /// Asked.
        value: usize,
        /// Built-in.
        builtin: usize,
    },
}

/// How [`Graph::render`] prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// One line per edge, then one per task.
    Text,
    /// Graphviz.
    Dot,
    /// Mermaid flowchart (renders on GitHub).
    Mermaid,
}

/// The contract's topics.
const BUILTIN_TOPICS: [&str; 9] = {
    use doggy_contract::topic::*;
    [
        LOW_STATE,
        JOINT_TARGETS,
        CAMERA_FRAME,
        TARGET,
        COMMAND,
        TELEMETRY,
        GROUND_TRUTH,
        SAFETY_STATUS,
        SAFETY_RESET,
    ]
};

/// Topics with more than one writer by design: not checked for a single writer.
const SHARED_TOPICS: [&str; 2] = [
    doggy_contract::topic::COMMAND,
    doggy_contract::topic::TELEMETRY,
];

/// A resolved, checked task graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Graph {
    /// Tasks, in the order given.
    pub tasks: Vec<GraphTask>,
    /// Edges, by topic.
    pub edges: Vec<GraphEdge>,
    /// `[graph.edges]` as configured (for topics outside the graph, telemetry).
    sizing: BTreeMap<String, EdgeSizing>,
}

impl Graph {
    /// Wire `tasks` as `config` says and check the result.
    pub fn resolve(config: &GraphConfig, tasks: &[TaskNode]) -> Result<Graph, GraphError> {
        for name in config.tasks.keys() {
            if !tasks.iter().any(|t| &t.name == name) {
                return Err(GraphError::UnknownTask(name.clone()));
            }
        }
        let graph = Self::wire(config, tasks)?;
        graph.check_writers()?;
        graph.check_readers()?;
        for topic in config.edges.keys() {
            if graph.edge(topic).is_none() && !BUILTIN_TOPICS.contains(&topic.as_str()) {
                return Err(GraphError::UnknownEdge(topic.clone()));
            }
        }
        Ok(graph)
    }

    /// The wiring of `tasks` alone, as [`Graph::resolve`] would give it in a graph with more
    /// tasks: each task's ports depend only on its own `[graph.tasks.X]` section and the
    /// edges' sizing. For an isolated task's own process (the parent checked the whole graph).
    pub fn resolve_part(config: &GraphConfig, tasks: &[TaskNode]) -> Result<Graph, GraphError> {
        Self::wire(config, tasks)
    }

    fn wire(config: &GraphConfig, tasks: &[TaskNode]) -> Result<Graph, GraphError> {
        let mut resolved = Vec::new();
        let mut edges: BTreeMap<String, GraphEdge> = BTreeMap::new();
        // Each edge's payload type's own topic: an edge is sized as that topic is.
        let mut type_sizing: BTreeMap<String, Sizing> = BTreeMap::new();
        for node in tasks {
            let wiring = config.tasks.get(&node.name);
            let mut side = |decls: &'static [PortDecl],
                            wired: Option<&BTreeMap<String, String>>,
                            direction: &'static str|
             -> Result<Vec<(PortDecl, String)>, GraphError> {
                for (i, d) in decls.iter().enumerate() {
                    if decls[..i].iter().any(|e| e.name == d.name) {
                        return Err(GraphError::DuplicatePort {
                            kind: node.kind.clone(),
                            direction,
                            port: d.name,
                        });
                    }
                }
                if let Some(wired) = wired {
                    for port in wired.keys() {
                        if !decls.iter().any(|d| d.name == port) {
                            return Err(GraphError::UnknownPort {
                                task: node.name.clone(),
                                kind: node.kind.clone(),
                                direction,
                                port: port.clone(),
                                known: names(decls),
                            });
                        }
                    }
                }
                let mut out = Vec::new();
                for d in decls {
                    let topic = wired
                        .and_then(|w| w.get(d.name))
                        .cloned()
                        .unwrap_or_else(|| d.name.to_string());
                    if topic.is_empty()
                        || !topic
                            .chars()
                            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
                    {
                        return Err(GraphError::BadTopic(topic));
                    }
                    let here = format!("{}.{}", node.name, d.name);
                    type_sizing.entry(topic.clone()).or_insert(d.sizing);
                    let edge = edges.entry(topic.clone()).or_insert_with(|| GraphEdge {
                        topic: topic.clone(),
                        type_name: d.type_name,
                        options: config
                            .edges
                            .get(&topic)
                            .copied()
                            .unwrap_or_default()
                            .apply(d.sizing),
                        writers: Vec::new(),
                        readers: Vec::new(),
                    });
                    if edge.type_name != d.type_name {
                        let first = edge
                            .writers
                            .iter()
                            .chain(&edge.readers)
                            .next()
                            .map(|(t, p)| format!("{t}.{p}"))
                            .unwrap_or_default();
                        return Err(GraphError::TypeMismatch {
                            topic,
                            first,
                            first_type: edge.type_name,
                            second: here,
                            second_type: d.type_name,
                        });
                    }
                    let end = (node.name.clone(), d.name);
                    if direction == "output" {
                        edge.writers.push(end);
                    } else {
                        edge.readers.push(end);
                    }
                    out.push((*d, topic));
                }
                Ok(out)
            };
            let inputs = side(node.ports.inputs, wiring.map(|w| &w.inputs), "input")?;
            let outputs = side(node.ports.outputs, wiring.map(|w| &w.outputs), "output")?;
            resolved.push(GraphTask {
                name: node.name.clone(),
                kind: node.kind.clone(),
                ports: node.ports,
                inputs,
                outputs,
            });
        }
        for (topic, sizing) in &config.edges {
            let builtin = type_sizing
                .get(topic)
                .copied()
                .or_else(|| doggy_contract::sizing_of_topic(topic))
                .unwrap_or(Sizing::DEFAULT);
            check_sizing(topic, sizing, builtin)?;
        }
        Ok(Graph {
            tasks: resolved,
            edges: edges.into_values().collect(),
            sizing: config.edges.clone(),
        })
    }

    fn check_writers(&self) -> Result<(), GraphError> {
        for edge in &self.edges {
            // A contract topic may be written from outside the run (`doggy-rt command`, a
            // camera driver, a reset); a topic the `[graph]` section made up and nobody
            // writes is a typo that would leave its readers waiting forever.
            if edge.writers.is_empty() && !BUILTIN_TOPICS.contains(&edge.topic.as_str()) {
                let (task, port) = edge.readers[0].clone();
                return Err(GraphError::NoWriter {
                    task,
                    port,
                    topic: edge.topic.clone(),
                });
            }
            let max = edge.options.max_publishers;
            let single = !SHARED_TOPICS.contains(&edge.topic.as_str());
            if edge.writers.len() > max || single && edge.writers.len() > 1 {
                return Err(GraphError::TooManyWriters {
                    topic: edge.topic.clone(),
                    writers: edge.writers.len(),
                    names: end_list(&edge.writers),
                    max: if single { 1 } else { max },
                });
            }
        }
        Ok(())
    }

    fn check_readers(&self) -> Result<(), GraphError> {
        for edge in &self.edges {
            let max = edge.options.max_subscribers;
            if edge.readers.len() > max {
                return Err(GraphError::TooManyReaders {
                    topic: edge.topic.clone(),
                    readers: edge.readers.len(),
                    names: end_list(&edge.readers),
                    max,
                });
            }
        }
        Ok(())
    }

    /// The task named `name`.
    pub fn task(&self, name: &str) -> Option<&GraphTask> {
        self.tasks.iter().find(|t| t.name == name)
    }

    /// The edge on `topic`.
    pub fn edge(&self, topic: &str) -> Option<&GraphEdge> {
        self.edges.iter().find(|e| e.topic == topic)
    }

    /// The bus [`Edge`] of `topic`: the graph's sizing, or the built-in one for a topic no
    /// task of the graph uses (telemetry, which every task writes through the runtime).
    pub fn bus_edge(&self, topic: &str) -> Edge {
        match self.edge(topic) {
            Some(e) => Edge {
                topic: e.topic.clone(),
                options: e.options,
            },
            None => {
                let mut edge = Edge {
                    topic: topic.to_string(),
                    options: doggy_contract::sizing_of_topic(topic).unwrap_or(Sizing::DEFAULT),
                };
                if let Some(s) = self.sizing.get(topic) {
                    edge.options = s.apply(edge.options);
                }
                edge
            }
        }
    }

    /// The ports of task `name` on `instance`, wired as the graph says. Call it on the thread
    /// that runs the task (ports are not `Send`).
    pub fn ports(&self, instance: &str, name: &str) -> Result<Ports, BusError> {
        let (declared, wired) = match self.task(name) {
            Some(t) => (
                t.ports,
                t.inputs
                    .iter()
                    .map(|(d, topic)| (Direction::Input, d.name, self.bus_edge(topic)))
                    .chain(
                        t.outputs
                            .iter()
                            .map(|(d, topic)| (Direction::Output, d.name, self.bus_edge(topic))),
                    )
                    .collect(),
            ),
            None => (TaskPorts::NONE, Vec::new()),
        };
        Ports::wired(instance, name, declared, wired)
    }

    /// The graph as text, Graphviz or Mermaid.
    pub fn render(&self, format: Format) -> String {
        let mut out = String::new();
        match format {
            Format::Text => {
                for e in &self.edges {
                    let ends = |v: &[(String, &'static str)]| {
                        if v.is_empty() {
                            "(outside the run)".to_string()
                        } else {
                            end_list(v)
                        }
                    };
                    let _ = writeln!(
                        out,
                        "{} -> {} -> {}   [{}, buffer {}, history {}, publishers {}]",
                        ends(&e.writers),
                        e.topic,
                        ends(&e.readers),
                        e.type_name,
                        e.options.subscriber_buffer,
                        e.options.history,
                        e.options.max_publishers
                    );
                }
                let _ = writeln!(out);
                for t in &self.tasks {
                    let _ = writeln!(
                        out,
                        "task {} (kind {}): in [{}] out [{}]",
                        t.name,
                        t.kind,
                        port_list(&t.inputs),
                        port_list(&t.outputs)
                    );
                }
            }
            Format::Dot => {
                let _ = writeln!(out, "digraph doggy_rt {{\n  rankdir=LR;");
                for t in &self.tasks {
                    let _ = writeln!(
                        out,
                        "  \"{}\" [shape=box, label=\"{}\\n({})\"];",
                        t.name, t.name, t.kind
                    );
                }
                for e in &self.edges {
                    let _ = writeln!(
                        out,
                        "  \"topic:{}\" [shape=ellipse, label=\"{}\\n{}\"];",
                        e.topic, e.topic, e.type_name
                    );
                    for (t, _) in &e.writers {
                        let _ = writeln!(out, "  \"{t}\" -> \"topic:{}\";", e.topic);
                    }
                    for (t, _) in &e.readers {
                        let _ = writeln!(out, "  \"topic:{}\" -> \"{t}\";", e.topic);
                    }
                }
                let _ = writeln!(out, "}}");
            }
            Format::Mermaid => {
                let _ = writeln!(out, "flowchart LR");
                for t in &self.tasks {
                    let _ = writeln!(
                        out,
                        "  {}[\"{}<br/>({})\"]",
                        mermaid_id(&t.name),
                        t.name,
                        t.kind
                    );
                }
                for e in &self.edges {
                    let id = format!("topic_{}", mermaid_id(&e.topic));
                    let _ = writeln!(out, "  {id}((\"{}\"))", e.topic);
                    for (t, _) in &e.writers {
                        let _ = writeln!(out, "  {} --> {id}", mermaid_id(t));
                    }
                    for (t, _) in &e.readers {
                        let _ = writeln!(out, "  {id} --> {}", mermaid_id(t));
                    }
                }
            }
        }
        out
    }
}

/// `[graph.edges.X]` may only enlarge the built-in sizing `b` of the edge (its payload
/// type's, for a topic the config made up).
fn check_sizing(topic: &str, sizing: &EdgeSizing, b: Sizing) -> Result<(), GraphError> {
    for (field, value, builtin) in [
        (
            "subscriber_buffer",
            sizing.subscriber_buffer,
            b.subscriber_buffer,
        ),
        ("history", sizing.history, b.history),
        ("max_publishers", sizing.max_publishers, b.max_publishers),
        ("max_subscribers", sizing.max_subscribers, b.max_subscribers),
        ("max_loaned", sizing.max_loaned, b.max_loaned),
        ("max_borrowed", sizing.max_borrowed, b.max_borrowed),
    ] {
        if let Some(value) = value {
            if value < builtin {
                return Err(GraphError::EdgeTooSmall {
                    topic: topic.to_string(),
                    field,
                    value,
                    builtin,
                });
            }
        }
    }
    Ok(())
}

fn names(decls: &[PortDecl]) -> String {
    if decls.is_empty() {
        return "none".into();
    }
    decls.iter().map(|d| d.name).collect::<Vec<_>>().join(", ")
}

fn port_list(ports: &[(PortDecl, String)]) -> String {
    ports
        .iter()
        .map(|(d, topic)| {
            if d.name == topic {
                d.name.to_string()
            } else {
                format!("{} = {topic}", d.name)
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// `task.port, task.port`: the ends of an edge.
fn end_list(ends: &[(String, &'static str)]) -> String {
    ends.iter()
        .map(|(t, p)| format!("{t}.{p}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn mermaid_id(name: &str) -> String {
    name.replace('-', "_")
}

#[cfg(test)]
mod tests {
    use super::*;
    use doggy_contract::{topic, CameraFrame, JointTargets, LowState, Message, Target};

    const PD: TaskPorts = TaskPorts {
        inputs: &[PortDecl::of::<JointTargets>(topic::JOINT_TARGETS)],
        outputs: &[PortDecl::of::<LowState>(topic::LOW_STATE)],
    };
    const POLICY: TaskPorts = TaskPorts {
        inputs: &[
            PortDecl::of::<LowState>(topic::LOW_STATE),
            PortDecl::of::<Target>(topic::TARGET),
        ],
        outputs: &[PortDecl::of::<JointTargets>(topic::JOINT_TARGETS)],
    };

    fn nodes() -> Vec<TaskNode> {
        vec![
            TaskNode::new("pd", "pd", PD),
            TaskNode::new("policy", "learned_policy", POLICY),
        ]
    }

    fn config(text: &str) -> GraphConfig {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn edge_sizing_overrides_one_field_and_keeps_the_rest() {
        let g = Graph::resolve(
            &config("[edges.low_state]\nsubscriber_buffer = 128\n"),
            &nodes(),
        )
        .unwrap();
        let e = g.edge("low_state").unwrap();
        let builtin = doggy_contract::LowState::SIZING;
        assert_eq!(e.options.subscriber_buffer, 128);
        assert_eq!(e.options.max_publishers, builtin.max_publishers);
        // The ports the graph hands out carry it.
        assert_eq!(g.bus_edge("low_state").options.subscriber_buffer, 128);
        assert_eq!(
            g.bus_edge("telemetry").options,
            doggy_contract::TaskTiming::SIZING,
            "a topic outside the graph keeps its built-in sizing"
        );
    }

    #[test]
    fn a_section_for_a_task_that_does_not_run_is_refused() {
        let e =
            Graph::resolve(&config("[tasks.estimator]\nkind = \"ekf\"\n"), &nodes()).unwrap_err();
        assert_eq!(e, GraphError::UnknownTask("estimator".into()));
    }

    #[test]
    fn a_topic_name_iceoryx2_cannot_carry_is_refused() {
        let e = Graph::resolve(
            &config("[tasks.pd.outputs]\nlow_state = \"low state\"\n"),
            &nodes(),
        )
        .unwrap_err();
        assert_eq!(e, GraphError::BadTopic("low state".into()));
    }

    #[test]
    fn rewiring_moves_both_ends_and_inputs_from_outside_are_allowed_on_contract_topics() {
        let g = Graph::resolve(
            &config(
                "[tasks.pd.outputs]\nlow_state = \"state_raw\"\n[tasks.policy.inputs]\nlow_state = \"state_raw\"\n",
            ),
            &nodes(),
        )
        .unwrap();
        assert!(g.edge("low_state").is_none());
        let e = g.edge("state_raw").unwrap();
        assert_eq!(e.writers, [("pd".to_string(), "low_state")]);
        assert_eq!(e.readers, [("policy".to_string(), "low_state")]);
        // `target` has no writer in this graph, but a contract topic may come from outside.
        assert!(g.edge("target").unwrap().writers.is_empty());
        let text = g.render(Format::Text);
        assert!(
            text.contains("task policy (kind learned_policy): in [low_state = state_raw, target]"),
            "{text}"
        );
    }

    #[test]
    fn duplicate_ports_unknown_edges_and_shrunk_edges_are_refused() {
        const TWICE: TaskPorts = TaskPorts {
            inputs: &[
                PortDecl::of::<LowState>(topic::LOW_STATE),
                PortDecl::of::<LowState>(topic::LOW_STATE),
            ],
            outputs: &[],
        };
        let mut n = nodes();
        n.push(TaskNode::new("twice", "twice", TWICE));
        assert!(matches!(
            Graph::resolve(&GraphConfig::default(), &n),
            Err(GraphError::DuplicatePort {
                port: "low_state",
                ..
            })
        ));
        assert_eq!(
            Graph::resolve(&config("[edges.low_sate]\nhistory = 2\n"), &nodes()).unwrap_err(),
            GraphError::UnknownEdge("low_sate".into())
        );
        let e = Graph::resolve(
            &config("[edges.low_state]\nsubscriber_buffer = 8\n"),
            &nodes(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("below the built-in 64"), "{e}");
    }

    #[test]
    fn more_readers_than_subscribers_is_refused_until_the_edge_is_enlarged() {
        const READER: TaskPorts = TaskPorts {
            inputs: &[PortDecl::of::<Target>(topic::TARGET)],
            outputs: &[],
        };
        let max = doggy_contract::Target::SIZING.max_subscribers;
        let mut n = nodes();
        for i in 0..max {
            n.push(TaskNode::new(&format!("reader{i}"), "reader", READER));
        }
        // policy + `max` readers: one more than the edge admits.
        let e = Graph::resolve(&GraphConfig::default(), &n).unwrap_err();
        assert!(
            matches!(&e, GraphError::TooManyReaders { topic, readers, max: m, .. }
                if topic == "target" && *readers == max + 1 && *m == max),
            "{e}"
        );
        assert!(e.to_string().contains("max_subscribers"), "{e}");
        let bigger = config(&format!("[edges.target]\nmax_subscribers = {}\n", max + 1));
        let g = Graph::resolve(&bigger, &n).unwrap();
        assert_eq!(g.edge("target").unwrap().readers.len(), max + 1);
    }

    #[test]
    fn an_edge_the_config_makes_up_may_be_enlarged_from_its_types_sizing_never_shrunk() {
        const CAMERA: TaskPorts = TaskPorts {
            inputs: &[],
            outputs: &[PortDecl::of::<CameraFrame>(topic::CAMERA_FRAME)],
        };
        const DETECTOR: TaskPorts = TaskPorts {
            inputs: &[PortDecl::of::<CameraFrame>(topic::CAMERA_FRAME)],
            outputs: &[],
        };
        let nodes = [
            TaskNode::new("camera", "camera", CAMERA),
            TaskNode::new("detector", "detector", DETECTOR),
        ];
        let wiring = "[tasks.camera.outputs]\ncamera_frame = \"frames_raw\"\n[tasks.detector.inputs]\ncamera_frame = \"frames_raw\"\n";
        let frame = doggy_contract::CameraFrame::SIZING;
        // Above a frame's 4 subscribers, below the default's 8: an enlargement.
        let g = Graph::resolve(
            &config(&format!(
                "{wiring}[edges.frames_raw]\nmax_subscribers = 6\n"
            )),
            &nodes,
        )
        .unwrap();
        assert_eq!(g.edge("frames_raw").unwrap().options.max_subscribers, 6);
        assert_eq!(
            g.edge("frames_raw").unwrap().options.max_borrowed,
            frame.max_borrowed
        );
        // Below a frame's 4 borrowed samples (perception holds that many): refused.
        let e = Graph::resolve(
            &config(&format!("{wiring}[edges.frames_raw]\nmax_borrowed = 2\n")),
            &nodes,
        )
        .unwrap_err();
        assert_eq!(
            e,
            GraphError::EdgeTooSmall {
                topic: "frames_raw".into(),
                field: "max_borrowed",
                value: 2,
                builtin: frame.max_borrowed,
            }
        );
    }

    #[test]
    fn a_topic_the_config_makes_up_is_sized_as_its_type() {
        let g = Graph::resolve(
            &config("[tasks.pd.outputs]\nlow_state = \"state_raw\"\n[tasks.policy.inputs]\nlow_state = \"state_raw\"\n"),
            &nodes(),
        )
        .unwrap();
        assert_eq!(
            g.edge("state_raw").unwrap().options,
            doggy_contract::LowState::SIZING
        );
    }

    #[test]
    fn a_part_of_the_graph_gets_the_same_ports_without_the_whole_graphs_checks() {
        let cfg = config(
            "[tasks.policy.inputs]\ntarget = \"target_smooth\"\n[tasks.other]\nkind = \"x\"\n",
        );
        let part = Graph::resolve_part(&cfg, &[TaskNode::new("policy", "learned_policy", POLICY)])
            .unwrap();
        let t = part.task("policy").unwrap();
        assert_eq!(t.inputs[1].1, "target_smooth");
    }
}
