//! A task's ports: the typed inputs and outputs it declares, and the edges (topics and their
//! sizing) the runtime's graph wired them to.
//!
//! A task never picks a topic itself: it asks its [`Ports`] for the publisher or subscriber
//! of a port *it declared* ([`TaskPorts`]), and gets whatever edge the graph connected that
//! port to. The same task code then runs in the built-in graph, behind a user's filter, or
//! in a test's own wiring.

use doggy_contract::Message;

use crate::{Bus, BusError, Publisher, Sizing, Subscriber};

/// One declared port: its name (unique among the task's inputs, and among its outputs) and
/// the contract type it carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortDecl {
    /// Port name; unwired, the port is on the topic of the same name.
    pub name: &'static str,
    /// [`Message::TYPE_NAME`] of its payload.
    pub type_name: &'static str,
    /// [`Message::SIZING`] of its payload: the built-in sizing of any topic it is wired to,
    /// whatever the topic is called.
    pub sizing: Sizing,
}

impl PortDecl {
    /// A port named `name` carrying `T`.
    pub const fn of<T: Message>(name: &'static str) -> Self {
        Self {
            name,
            type_name: T::TYPE_NAME,
            sizing: T::SIZING,
        }
    }
}

/// Which side of a task a port is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// The task subscribes.
    Input,
    /// The task publishes.
    Output,
}

/// What a task kind reads and writes. The graph checks every wiring against it, prints it
/// (`doggy-rt graph`), and a task that opens a port it did not declare gets an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TaskPorts {
    /// Ports the task subscribes to.
    pub inputs: &'static [PortDecl],
    /// Ports the task publishes on.
    pub outputs: &'static [PortDecl],
}

impl TaskPorts {
    /// A task with neither.
    pub const NONE: Self = Self {
        inputs: &[],
        outputs: &[],
    };
}

/// A topic with its service sizing: what one edge of the graph is on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Edge {
    /// Topic; the service is `<instance>/<topic>`.
    pub topic: String,
    /// Sizing; every opener of a service must ask for the same (or less).
    pub options: Sizing,
}

impl Edge {
    /// `topic` carrying `T`, sized as `T`'s own topic is.
    pub fn of<T: Message>(topic: &str) -> Self {
        Self {
            topic: topic.to_string(),
            options: T::SIZING,
        }
    }
}

/// The ports of one task on one instance's bus.
pub struct Ports {
    bus: Bus,
    task: String,
    declared: Option<TaskPorts>,
    wired: Vec<(Direction, &'static str, Edge)>,
    /// The run's latency collection, if these ports belong to a run.
    latencies: Option<crate::latency::Latencies>,
}

impl Ports {
    /// Ports of a task outside any graph (tests, tools): every port is on the topic of its own
    /// name with the built-in sizing, and any port may be opened.
    pub fn open(instance: &str) -> Result<Self, BusError> {
        Ok(Self {
            bus: Bus::open(instance)?,
            task: String::new(),
            declared: None,
            wired: Vec::new(),
            latencies: None,
        })
    }

    /// Ports of task `task` as a graph wired them: `wired` maps (direction, port) to edges (a
    /// declared port missing from it is on the topic of its own name). Opening a port `task`
    /// did not declare, or with another type, is an error.
    pub fn wired(
        instance: &str,
        task: &str,
        declared: TaskPorts,
        wired: Vec<(Direction, &'static str, Edge)>,
    ) -> Result<Self, BusError> {
        Ok(Self {
            bus: Bus::open(instance)?,
            task: task.to_string(),
            declared: Some(declared),
            wired,
            latencies: None,
        })
    }

    /// The same ports, filing their subscribers' latencies (and [`Ports::latency_recorder`]s)
    /// under this task in the run's `latencies`.
    pub fn with_latencies(mut self, latencies: crate::latency::Latencies) -> Self {
        self.latencies = Some(latencies);
        self
    }

    /// A latency recorder for probe `name` (service `<instance>/<name>`) of this task,
    /// filed like its subscribers: the PD loop's end-to-end probes.
    pub fn latency_recorder(&self, name: &str) -> crate::latency::Recorder {
        let service = self.bus.service_name(name);
        match &self.latencies {
            Some(run) => run.recorder(&service, &self.task),
            None => crate::latency::Recorder::unfiled(&service, &self.task),
        }
    }

    fn subscriber_on<T: Message>(&self, edge: &Edge) -> Result<Subscriber<T>, BusError> {
        match &self.latencies {
            Some(run) => self.bus.subscriber_filed(edge, &self.task, run),
            None => self.bus.subscriber_on(edge),
        }
    }

    /// The runtime instance.
    pub fn instance(&self) -> &str {
        self.bus.instance()
    }

    /// The publisher of output port `port`.
    pub fn publisher<T: Message>(&self, port: &'static str) -> Result<Publisher<T>, BusError> {
        let edge = self.edge::<T>(port, true)?;
        self.bus.publisher_on(&edge)
    }

    /// The subscriber of input port `port`.
    pub fn subscriber<T: Message>(&self, port: &'static str) -> Result<Subscriber<T>, BusError> {
        let edge = self.edge::<T>(port, false)?;
        // Latencies are filed under the task the graph built these ports for.
        self.subscriber_on(&edge)
    }

    /// A subscriber on `edge`, which need not be one of this task's ports: for a task that
    /// observes the whole graph (the MCAP recorder records every edge it is told of), never
    /// for one that computes from its inputs — those declare them, so the graph shows them.
    pub fn tap<T: Message>(&self, edge: &Edge) -> Result<Subscriber<T>, BusError> {
        self.subscriber_on(edge)
    }

    fn edge<T: Message>(&self, port: &'static str, output: bool) -> Result<Edge, BusError> {
        if let Some(decl) = &self.declared {
            let ports = if output { decl.outputs } else { decl.inputs };
            let undeclared = || BusError::Undeclared {
                task: self.task.clone(),
                port,
                direction: if output { "output" } else { "input" },
                type_name: T::TYPE_NAME,
            };
            let p = ports
                .iter()
                .find(|p| p.name == port)
                .ok_or_else(undeclared)?;
            if p.type_name != T::TYPE_NAME {
                return Err(undeclared());
            }
        }
        let direction = if output {
            Direction::Output
        } else {
            Direction::Input
        };
        Ok(self
            .wired
            .iter()
            .find(|(d, p, _)| *d == direction && *p == port)
            .map_or_else(|| Edge::of::<T>(port), |(_, _, e)| e.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
    #[repr(C)]
    struct Pt {
        x: u64,
    }
    impl Message for Pt {
        const TYPE_NAME: &'static str = "test::Pt";
        const TOPIC: &'static str = "pt";
    }

    const FILTER: TaskPorts = TaskPorts {
        inputs: &[PortDecl::of::<Pt>("pt")],
        outputs: &[PortDecl::of::<Pt>("pt")],
    };

    #[test]
    fn an_input_and_an_output_of_one_name_go_to_their_own_topics() {
        let inst = format!("portstest-dir-{}", std::process::id());
        let ports = Ports::wired(
            &inst,
            "filter",
            FILTER,
            vec![
                (Direction::Input, "pt", Edge::of::<Pt>("pt_raw")),
                (Direction::Output, "pt", Edge::of::<Pt>("pt_smooth")),
            ],
        )
        .unwrap();
        let mut out = ports.publisher::<Pt>("pt").unwrap();
        let mut input = ports.subscriber::<Pt>("pt").unwrap();
        let bus = Bus::open(&inst).unwrap();
        let mut raw = bus.publisher_on::<Pt>(&Edge::of::<Pt>("pt_raw")).unwrap();
        let mut smooth = bus
            .subscriber_on::<Pt>(&Edge::of::<Pt>("pt_smooth"))
            .unwrap();
        raw.publish(&Pt { x: 1 }).unwrap();
        out.publish(&Pt { x: 2 }).unwrap();
        let (mut a, mut b) = (Pt::default(), Pt::default());
        assert!(
            input.latest_into(&mut a).unwrap() && a.x == 1,
            "input on pt_raw"
        );
        assert!(
            smooth.latest_into(&mut b).unwrap() && b.x == 2,
            "output on pt_smooth"
        );
        assert_eq!(out.topic(), "pt_smooth");
    }

    #[test]
    fn a_port_the_task_did_not_declare_is_refused_by_name() {
        let inst = format!("portstest-undeclared-{}", std::process::id());
        let ports = Ports::wired(&inst, "filter", TaskPorts::NONE, Vec::new()).unwrap();
        let err = ports.publisher::<Pt>("pt").err().expect("undeclared");
        assert!(
            err.to_string()
                .contains("task `filter` opened output port `pt` of type test::Pt"),
            "{err}"
        );
    }
}
