//! Typed publish-subscribe over iceoryx2 `ipc` shared memory, scoped to a runtime instance.
//!
//! - Every service is named `<instance>/<topic>`, so two runtimes (or parallel tests) on one
//!   machine never cross wires, and any other process can attach by name.
//! - Every service is opened with a required `contract_version` attribute: a peer built from
//!   a different message contract fails to connect with a clear error instead of misreading
//!   bytes.
//! - Payloads are plain old data ([`bytemuck::Pod`]), so each publisher keeps a running
//!   hash of every byte it sent: [`Publisher::trace`]. Lockstep runs combine these into the
//!   run's `trace_hash`.
//! - Large payloads are written in place in a loaned shared-memory sample and read in place
//!   from the received one: no copy between producer and consumer.
//!
//! - One namespace per user, whatever the environment: every node uses
//!   [`iceoryx_config`] (root in the user's private [`runtime_dir`], a per-user file prefix),
//!   never a config file found from the working directory, so every process of a user's
//!   runtime — and only those — meet on the same bus.
//! - Crashed peers leave no trouble behind: [`cleanup_dead_nodes`] (and every [`Bus::open`])
//!   removes what dead processes left in shared memory. iceoryx2 0.9 creates every segment
//!   owner-only (see `docs/isolation.md`).
//! - Every sample carries a bus-level [`Stamp`] (an iceoryx2 user header, outside the payload
//!   and outside the trace hash) with the time it was sent; every subscriber records
//!   send → receive latency of every sample it takes into an HDR histogram (no allocation
//!   after start-up), collected per service and receiving task into the run's [`latency::Latencies`].
//!
//! Apart from the sizing of the contract's topics, this crate knows nothing about robots; the
//! message types come from the contract crate as
//! [`Message`]s, and this crate adds what iceoryx2 needs: the `ZeroCopySend` marker (on
//! [`Wire`]) and the service sizing ([`Sizing`]). Which topic a task's port is wired
//! to is the runtime graph's decision, handed to the task as [`Ports`].
//!
//! ```
//! use doggy_bus::{Bus, Message};
//!
//! #[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
//! #[repr(C)]
//! struct Ping { seq: u64 }
//! impl Message for Ping {
//!     const TYPE_NAME: &'static str = "example::Ping";
//!     const TOPIC: &'static str = "ping";
//! }
//!
//! let bus = Bus::open(&format!("doc-{}", std::process::id())).unwrap();
//! let mut publisher = bus.publisher::<Ping>().unwrap();
//! let mut subscriber = bus.subscriber::<Ping>().unwrap();
//! publisher.publish(&Ping { seq: 7 }).unwrap();
//! let mut got = Ping::default();
//! assert!(subscriber.latest_into(&mut got).unwrap());
//! assert_eq!(got.seq, 7);
//! ```

use std::fmt::Debug;

use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample as IoxSample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};

pub mod instance_lock;
pub mod latency;
mod ports;
pub mod runtime_dir;
pub use doggy_contract::{Message, Sizing};
pub use latency::Stamp;
pub use ports::{Direction, Edge, PortDecl, Ports, TaskPorts};

/// How often opening a service is retried while another node is creating it (5 ms apart).
const SERVICE_OPEN_ATTEMPTS: u32 = 400;

/// The attribute every service carries.
pub const VERSION_ATTRIBUTE: &str = "doggy.contract_version";

/// How a [`Message`] travels in iceoryx2: the same bytes (`repr(transparent)`), with the
/// `ZeroCopySend` marker and the contract's type name, which iceoryx2 compares when a port
/// connects.
#[derive(Debug, Clone, Copy)]
#[repr(transparent)]
pub struct Wire<T>(pub T);

// SAFETY: `T: Message` is `Pod` (no pointers, no padding, every bit pattern valid), so its
// bytes mean the same in every process that maps them; `Wire<T>` has exactly `T`'s layout;
// the type name is the contract's, the same for every build with this layout (a layout
// change bumps `CONTRACT_VERSION`, which the service attribute checks).
unsafe impl<T: Message> ZeroCopySend for Wire<T> {
    unsafe fn type_name() -> &'static str {
        T::TYPE_NAME
    }
}

/// Why a bus operation failed. Each message names the service.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The instance name is not a valid service-name prefix.
    #[error("invalid instance name `{0}`: use letters, digits, '-' and '_'")]
    BadInstance(String),
    /// The iceoryx2 node could not be created (shared memory unavailable?).
    #[error("could not create the iceoryx2 node: {0}")]
    Node(String),
    /// The private directory of the bus is missing, unusable or not private.
    #[error(transparent)]
    RuntimeDir(#[from] runtime_dir::RuntimeDirError),
    /// Opening or creating a service failed, including a contract version mismatch.
    #[error("could not open service `{service}`: {reason}")]
    Service {
        /// Full service name.
        service: String,
        /// What went wrong.
        reason: String,
    },
    /// Creating a publisher or subscriber failed (too many ports?).
    #[error("could not create a {port} on `{service}`: {reason}")]
    Port {
        /// "publisher" or "subscriber".
        port: &'static str,
        /// Full service name.
        service: String,
        /// What went wrong.
        reason: String,
    },
    /// A task opened a port its [`TaskPorts`] does not declare (or with another type): the
    /// graph would not show, or check, that edge.
    #[error("task `{task}` opened {direction} port `{port}` of type {type_name}, which it does not declare")]
    Undeclared {
        /// Task.
        task: String,
        /// Port.
        port: &'static str,
        /// "input" or "output".
        direction: &'static str,
        /// Type it asked for.
        type_name: &'static str,
    },
    /// Loan, send or receive failed.
    #[error("{op} on `{service}` failed: {reason}")]
    Transfer {
        /// Operation.
        op: &'static str,
        /// Full service name.
        service: String,
        /// What went wrong.
        reason: String,
    },
}

/// The iceoryx2 configuration of every doggy-rt node: iceoryx2's defaults with the root in
/// this user's [`runtime_dir`] (`<dir>/iceoryx2/`, 0700) and the file prefix `doggy<uid>_`
/// (its shared memory in `/dev/shm` is then this user's alone too). Built once per process;
/// no `iceoryx2.toml` is read, so the working directory never changes which bus a process
/// joins.
pub fn iceoryx_config() -> Result<&'static Config, BusError> {
    static CONFIG: std::sync::OnceLock<Result<Config, BusError>> = std::sync::OnceLock::new();
    let made = CONFIG.get_or_init(|| {
        let root = runtime_dir::path()?.join("iceoryx2");
        runtime_dir::private_dir(&root)?;
        let mut config = Config::default();
        let root = format!("{}/", root.display());
        let path = iceoryx2::prelude::Path::new(root.as_bytes())
            .map_err(|e| BusError::Node(format!("iceoryx2 root {root}: {e:?}")))?;
        config.global.set_root_path(&path);
        // SAFETY: getuid has no preconditions and cannot fail.
        let prefix = format!("doggy{}_", unsafe { libc::getuid() });
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|e| BusError::Node(format!("iceoryx2 prefix {prefix}: {e:?}")))?;
        Ok(config)
    });
    match made {
        Ok(c) => Ok(c),
        Err(BusError::RuntimeDir(e)) => Err(BusError::RuntimeDir(e.clone())),
        Err(e) => Err(BusError::Node(e.to_string())),
    }
}

/// Check an instance name: 1–64 letters, digits, '-' and '_' (it prefixes service names and
/// names files).
pub fn check_instance(instance: &str) -> Result<(), BusError> {
    let valid = !instance.is_empty()
        && instance.len() <= 64
        && instance
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if valid {
        Ok(())
    } else {
        Err(BusError::BadInstance(instance.to_string()))
    }
}

/// The iceoryx2 node name of every [`Bus`] of `instance`: `doggy/<instance>`.
pub fn node_name(instance: &str) -> String {
    format!("doggy/{instance}")
}

/// What [`cleanup_dead_nodes`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DeadNodeCleanup {
    /// Dead nodes whose shared memory, ports and service registrations were removed.
    pub cleaned: u64,
    /// Dead nodes that could not be removed (another user's, or still being cleaned).
    pub failed: u64,
}

/// Remove everything that processes which died without cleaning up (`kill -9`, a crash, a
/// power cut) left in shared memory: their nodes, their ports in every service, and the
/// services no live node uses any more, so they are recreated fresh on next use. Nodes of
/// any instance are cleaned (a dead node is dead whoever owned it); a cleanup another
/// process is already doing is waited for, up to 1 s per node. Call it once at start-up,
/// before the first [`Bus::open`].
pub fn cleanup_dead_nodes() -> DeadNodeCleanup {
    let Ok(config) = iceoryx_config() else {
        // No usable namespace: `Bus::open` says why; there is nothing of ours to clean.
        return DeadNodeCleanup::default();
    };
    let state = Node::<ipc::Service>::blocking_cleanup_dead_nodes(
        config,
        std::time::Duration::from_secs(1),
    );
    DeadNodeCleanup {
        cleaned: state.cleanups,
        failed: state.failed_cleanups,
    }
}

/// The publish-subscribe topics of `instance` that exist now (whichever process made them),
/// each with the [`Message::TYPE_NAME`] it carries, sorted by topic: what a tool attaching
/// from outside a run (`doggy-rt record`) can find without the run's graph.
pub fn topics(instance: &str) -> Result<Vec<(String, String)>, BusError> {
    check_instance(instance)?;
    let prefix = format!("{instance}/");
    let mut found = Vec::new();
    ipc::Service::list(iceoryx_config()?, |service| {
        let details = &service.static_details;
        use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as Pattern;
        if let (Some(topic), Pattern::PublishSubscribe(ps)) = (
            details.name().as_str().strip_prefix(&prefix),
            details.messaging_pattern(),
        ) {
            let type_name = ps.message_type_details().payload.type_name().to_string();
            found.push((topic.to_string(), type_name));
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Node(format!("cannot list the services of `{instance}`: {e:?}")))?;
    found.sort();
    found.dedup();
    Ok(found)
}

/// An iceoryx2 node scoped to one runtime instance, shared by every `Bus` of that instance
/// on one thread: the tasks of a lockstep run (one thread) share one node, each real-time
/// task thread has its own. Creating and removing a node is file-system work (its
/// directory, liveness lock and details): once per thread, not once per task, is what keeps
/// a short `doggy-rt eval` trial's set-up small.
pub struct Bus {
    node: std::rc::Rc<Node<ipc::Service>>,
    instance: String,
}

thread_local! {
    /// This thread's live nodes by instance (weak: the last `Bus` of an instance removes it).
    static NODES: std::cell::RefCell<Vec<(String, std::rc::Weak<Node<ipc::Service>>)>> =
        const { std::cell::RefCell::new(Vec::new()) };
}

impl Bus {
    /// Create a node for `instance`. Dead nodes left by crashed processes are cleaned up first.
    pub fn open(instance: &str) -> Result<Self, BusError> {
        check_instance(instance)?;
        let shared = NODES.with(|n| {
            let mut nodes = n.borrow_mut();
            nodes.retain(|(_, w)| w.strong_count() > 0);
            nodes
                .iter()
                .find(|(i, _)| i == instance)
                .and_then(|(_, w)| w.upgrade())
        });
        if let Some(node) = shared {
            return Ok(Self {
                node,
                instance: instance.to_string(),
            });
        }
        // Named after the instance, so `Node::list` (and iceoryx2's tools) show which
        // runtime a node belongs to. Creating a node also removes the stale resources of
        // dead nodes (iceoryx2's `cleanup_dead_nodes_on_creation`, on by default), without
        // waiting for a cleanup another process has in hand; [`cleanup_dead_nodes`] waits.
        let node_name = NodeName::new(&node_name(instance))
            .map_err(|e| BusError::Node(format!("node name: {e:?}")))?;
        let node = NodeBuilder::new()
            .config(iceoryx_config()?)
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| BusError::Node(format!("{e:?}")))?;
        let node = std::rc::Rc::new(node);
        NODES.with(|n| {
            n.borrow_mut()
                .push((instance.to_string(), std::rc::Rc::downgrade(&node)));
        });
        Ok(Self {
            node,
            instance: instance.to_string(),
        })
    }

    /// The runtime instance this node belongs to.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// Full service name of a topic.
    pub fn service_name(&self, topic: &str) -> String {
        format!("{}/{}", self.instance, topic)
    }

    fn service<T: Message>(
        &self,
        edge: &Edge,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<
            ipc::Service,
            Wire<T>,
            Stamp,
        >,
        BusError,
    > {
        let name = self.service_name(&edge.topic);
        let err = |reason: String| BusError::Service {
            service: name.clone(),
            reason,
        };
        let service_name: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| err(format!("bad name: {e:?}")))?;
        let key = AttributeKey::try_from(VERSION_ATTRIBUTE).map_err(|e| err(format!("{e:?}")))?;
        let value = AttributeValue::try_from(T::VERSION.to_string().as_str())
            .map_err(|e| err(format!("{e:?}")))?;
        let verifier = AttributeVerifier::new()
            .require(&key, &value)
            .map_err(|e| err(format!("{e:?}")))?;
        let o = edge.options;
        // Several tasks open the same services at start-up, each on its own thread: a peer
        // may be half-way through creating one. That state is transient; wait it out (start-up
        // only, never on the hot path).
        let mut attempt = 0;
        loop {
            let result = self
                .node
                .service_builder(&service_name)
                .publish_subscribe::<Wire<T>>()
                .user_header::<Stamp>()
                .subscriber_max_buffer_size(o.subscriber_buffer)
                .history_size(o.history)
                .max_publishers(o.max_publishers)
                .max_subscribers(o.max_subscribers)
                .subscriber_max_borrowed_samples(o.max_borrowed)
                .enable_safe_overflow(true)
                .open_or_create_with_attributes(&verifier);
            let e = match result {
                Ok(service) => return Ok(service),
                Err(e) => e,
            };
            use iceoryx2::service::builder::publish_subscribe::{
                PublishSubscribeCreateError as C, PublishSubscribeOpenError as O,
                PublishSubscribeOpenOrCreateError as E,
            };
            let transient = matches!(
                e,
                E::SystemInFlux
                    | E::PublishSubscribeOpenError(
                        O::HangsInCreation | O::DoesNotExist | O::IsMarkedForDestruction
                    )
                    | E::PublishSubscribeCreateError(
                        C::IsBeingCreatedByAnotherInstance | C::AlreadyExists | C::HangsInCreation
                    )
            );
            attempt += 1;
            if transient && attempt < SERVICE_OPEN_ATTEMPTS {
                // Still stuck after 0.5 s: its creator may have died half-way (`kill -9`
                // during start-up). Removing dead nodes frees what they held.
                if attempt % 100 == 0 {
                    if let Ok(config) = iceoryx_config() {
                        Node::<ipc::Service>::try_cleanup_dead_nodes(config);
                    }
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
                continue;
            }
            let hint = match &e {
                E::PublishSubscribeOpenError(O::IncompatibleAttributes) => format!(
                    " (the service exists with another {VERSION_ATTRIBUTE}; this build speaks version {})",
                    T::VERSION
                ),
                _ => String::new(),
            };
            return Err(err(format!("{e:?}{hint}")));
        }
    }

    /// A publisher on `T`'s own topic ([`Message::TOPIC`]) with its built-in sizing: for
    /// tools and tests. Tasks get theirs from [`Ports`], wired by the runtime's graph.
    pub fn publisher<T: Message>(&self) -> Result<Publisher<T>, BusError> {
        self.publisher_on(&Edge::of::<T>(T::TOPIC))
    }

    /// A subscriber on `T`'s own topic with its built-in sizing (see [`Bus::publisher`]).
    pub fn subscriber<T: Message>(&self) -> Result<Subscriber<T>, BusError> {
        self.subscriber_on(&Edge::of::<T>(T::TOPIC))
    }

    /// A publisher for `T` on `edge`.
    pub fn publisher_on<T: Message>(&self, edge: &Edge) -> Result<Publisher<T>, BusError> {
        let service = self.service::<T>(edge)?;
        let name = self.service_name(&edge.topic);
        let inner = service
            .publisher_builder()
            .max_loaned_samples(edge.options.max_loaned)
            .create()
            .map_err(|e| BusError::Port {
                port: "publisher",
                service: name.clone(),
                reason: format!("{e:?}"),
            })?;
        Ok(Publisher {
            inner,
            service: name,
            topic: edge.topic.clone(),
            sent: 0,
            hash: 0,
            _node: self.node.clone(),
        })
    }

    /// A subscriber for `T` on `edge` whose latencies belong to no run (a tool's; see
    /// [`Bus::subscriber_filed`]).
    pub fn subscriber_on<T: Message>(&self, edge: &Edge) -> Result<Subscriber<T>, BusError> {
        self.subscriber_for(edge, None)
    }

    /// A subscriber for `T` on `edge` whose latencies go to the run's `latencies` under
    /// task `owner` when it is dropped (a task's `Ports` make theirs so).
    pub fn subscriber_filed<T: Message>(
        &self,
        edge: &Edge,
        owner: &str,
        latencies: &latency::Latencies,
    ) -> Result<Subscriber<T>, BusError> {
        self.subscriber_for(edge, Some((owner, latencies)))
    }

    fn subscriber_for<T: Message>(
        &self,
        edge: &Edge,
        filed: Option<(&str, &latency::Latencies)>,
    ) -> Result<Subscriber<T>, BusError> {
        let service = self.service::<T>(edge)?;
        let name = self.service_name(&edge.topic);
        let inner = service
            .subscriber_builder()
            .create()
            .map_err(|e| BusError::Port {
                port: "subscriber",
                service: name.clone(),
                reason: format!("{e:?}"),
            })?;
        let latency = match filed {
            Some((owner, run)) => run.recorder(&name, owner),
            None => latency::Recorder::unfiled(&name, ""),
        };
        Ok(Subscriber {
            inner,
            service: name,
            latency,
            last_sent_ns: 0,
            check: None,
            _node: self.node.clone(),
        })
    }
}

/// What a publisher has sent: count and running hash of every payload byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Trace {
    /// Samples sent.
    pub sent: u64,
    /// xxh3 chained over every sent payload, in order.
    pub hash: u64,
}

/// Publishers that report their [`Trace`]s, keyed by topic.
pub trait Traced {
    /// (topic, trace) of every publisher this component owns.
    fn traces(&self) -> Vec<(String, Trace)>;
}

impl<T: Traced + ?Sized> Traced for Box<T> {
    fn traces(&self) -> Vec<(String, Trace)> {
        (**self).traces()
    }
}

/// One hash over many publishers' traces, independent of the order they are given in
/// (sorted by topic first). Equal iff every service saw the same bytes in the same order.
pub fn combine_traces(traces: &[(String, Trace)]) -> u64 {
    let mut sorted: Vec<&(String, Trace)> = traces.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    let mut h = 0u64;
    for (name, t) in sorted {
        h = xxhash_rust::xxh3::xxh3_64_with_seed(name.as_bytes(), h);
        h = xxhash_rust::xxh3::xxh3_64_with_seed(&t.sent.to_le_bytes(), h);
        h = xxhash_rust::xxh3::xxh3_64_with_seed(&t.hash.to_le_bytes(), h);
    }
    h
}

/// Publishes `T` on its topic.
pub struct Publisher<T: Message> {
    inner: IoxPublisher<ipc::Service, Wire<T>, Stamp>,
    service: String,
    topic: String,
    sent: u64,
    hash: u64,
    /// The node outlives its ports, whoever drops the [`Bus`] first.
    _node: std::rc::Rc<Node<ipc::Service>>,
}

/// A loaned, zero-initialised shared-memory sample, written in place and then sent with
/// [`Publisher::send`]. Can be held (for example to model a camera's latency).
pub struct Loan<T: Message> {
    sample: SampleMut<ipc::Service, Wire<T>, Stamp>,
}

impl<T: Message> Loan<T> {
    /// The payload, in shared memory.
    pub fn payload_mut(&mut self) -> &mut T {
        &mut self.sample.payload_mut().0
    }
    /// The payload.
    pub fn payload(&self) -> &T {
        &self.sample.payload().0
    }
}

impl<T: Message> Publisher<T> {
    /// Copy a (small) message into a sample and send it.
    pub fn publish(&mut self, msg: &T) -> Result<(), BusError> {
        let sample = self.inner.loan_uninit().map_err(|e| self.err("loan", e))?;
        let sample = sample.write_payload(Wire(*msg));
        self.hash_and_send(sample)
    }

    /// Loan a zeroed sample to fill in place (for large payloads).
    pub fn loan_zeroed(&mut self) -> Result<Loan<T>, BusError> {
        let mut sample = self.inner.loan_uninit().map_err(|e| self.err("loan", e))?;
        // SAFETY: `T: Pod` (so `T: Zeroable`): the all-zero bit pattern is a valid `T` (and
        // `Wire<T>`, which is `repr(transparent)`), and
        // `write_bytes` initialises the whole payload before `assume_init`.
        let sample = unsafe {
            sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
            sample.assume_init()
        };
        Ok(Loan { sample })
    }

    /// Send a loaned sample.
    pub fn send(&mut self, loan: Loan<T>) -> Result<(), BusError> {
        self.hash_and_send(loan.sample)
    }

    fn hash_and_send(
        &mut self,
        mut sample: SampleMut<ipc::Service, Wire<T>, Stamp>,
    ) -> Result<(), BusError> {
        self.hash = xxhash_rust::xxh3::xxh3_64_with_seed(
            bytemuck::bytes_of(&sample.payload().0),
            self.hash,
        );
        self.sent += 1;
        // Stamped last, right before the send: the header is not part of the trace.
        sample.user_header_mut().sent_ns = latency::now_ns();
        sample.send().map_err(|e| self.err("send", e))?;
        Ok(())
    }

    /// Connect the subscribers that appeared since the last send and hand them the history.
    /// A send does this by itself; a publisher that sends only on change (`SafetyStatus`)
    /// must call it now and then, or a late reader (`doggy-rt top`) never sees the value in
    /// force. Allocation-free unless a subscriber came or went.
    pub fn update_connections(&mut self) -> Result<(), BusError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.inner
            .update_connections()
            .map_err(|e| self.err("update connections", e))
    }

    /// Count and hash of everything sent so far.
    pub fn trace(&self) -> Trace {
        Trace {
            sent: self.sent,
            hash: self.hash,
        }
    }

    /// Full service name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Topic (the service name without the instance prefix): what traces are keyed by, so
    /// runs under different instance names compare equal.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    fn err(&self, op: &'static str, e: impl Debug) -> BusError {
        BusError::Transfer {
            op,
            service: self.service.clone(),
            reason: format!("{e:?}"),
        }
    }
}

/// A received sample, read in place in shared memory.
pub struct Sample<T: Message>(IoxSample<ipc::Service, Wire<T>, Stamp>);

impl<T: Message> Sample<T> {
    /// The payload, in shared memory.
    pub fn payload(&self) -> &T {
        &self.0.payload().0
    }

    /// The bus stamp it was sent with.
    pub fn stamp(&self) -> &Stamp {
        self.0.user_header()
    }
}

/// Receives `T` from its topic. Records the send → receive latency of every sample it hands
/// out (for [`Subscriber::latest_into`] and [`Subscriber::latest_sample`]: the newest, which is
/// the one handed out).
pub struct Subscriber<T: Message> {
    inner: IoxSubscriber<ipc::Service, Wire<T>, Stamp>,
    service: String,
    latency: latency::Recorder,
    last_sent_ns: u64,
    check: Option<fn(&T) -> bool>,
    /// The node outlives its ports, whoever drops the [`Bus`] first.
    _node: std::rc::Rc<Node<ipc::Service>>,
}

impl<T: Message> Subscriber<T> {
    /// Topic: the service name without the instance prefix (instance names hold no `/`).
    pub fn topic(&self) -> &str {
        self.service
            .split_once('/')
            .map_or(&self.service, |(_, t)| t)
    }

    /// Hand out only samples for which `check` holds; the others are dropped unread and
    /// counted ([`Subscriber::refused`], and [`latency::Latency::refused`] after the run).
    /// For samples that may come from another process: the bytes are in shared memory that
    /// any process of the user can write (see `docs/isolation.md`, "Trust boundaries").
    /// `check` runs on the sample in place; it must not allocate (it runs in the hot loops).
    pub fn checked(mut self, check: fn(&T) -> bool) -> Self {
        self.check = Some(check);
        self
    }

    /// Samples refused by the [`Subscriber::checked`] check so far.
    pub fn refused(&self) -> u64 {
        self.latency.refused()
    }

    /// Drain everything queued and copy the newest into `dst`. Returns whether anything new
    /// arrived. Periodic consumers want the freshest value, not a backlog.
    pub fn latest_into(&mut self, dst: &mut T) -> Result<bool, BusError> {
        let mut got = None;
        while let Some(sample) = self.take()? {
            *dst = *sample.payload();
            got = Some(sample.stamp().sent_ns);
        }
        // Only the sample kept counts as received: the older ones are superseded unread.
        if let Some(sent) = got {
            self.received(sent);
        }
        Ok(got.is_some())
    }

    /// Drain everything queued and keep only the newest sample, without copying it.
    pub fn latest_sample(&mut self) -> Result<Option<Sample<T>>, BusError> {
        let mut newest = None;
        while let Some(sample) = self.take()? {
            newest = Some(sample);
        }
        if let Some(s) = &newest {
            self.received(s.stamp().sent_ns);
        }
        Ok(newest)
    }

    /// Call `f` on every queued sample in order; returns how many.
    pub fn drain(&mut self, mut f: impl FnMut(&T)) -> Result<usize, BusError> {
        let mut n = 0;
        while let Some(sample) = self.receive()? {
            f(sample.payload());
            n += 1;
        }
        Ok(n)
    }

    /// The next queued sample, if any. Its send → receive latency is recorded.
    pub fn receive(&mut self) -> Result<Option<Sample<T>>, BusError> {
        let sample = self.take()?;
        if let Some(s) = &sample {
            self.received(s.stamp().sent_ns);
        }
        Ok(sample)
    }

    fn take(&mut self) -> Result<Option<Sample<T>>, BusError> {
        loop {
            let sample = self.inner.receive().map_err(|e| BusError::Transfer {
                op: "receive",
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
            match (sample.map(Sample), self.check) {
                (Some(s), Some(check)) if !check(s.payload()) => self.latency.refuse(),
                (sample, _) => return Ok(sample),
            }
        }
    }

    fn received(&mut self, sent_ns: u64) {
        self.last_sent_ns = sent_ns;
        self.latency
            .record(latency::now_ns().saturating_sub(sent_ns));
    }

    /// Bus send time ([`Stamp::sent_ns`]) of the last sample received, ns on the bus clock
    /// (0 before the first).
    pub fn last_sent_ns(&self) -> u64 {
        self.last_sent_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::node::NodeView;

    #[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
    #[repr(C)]
    struct Small {
        a: u64,
        b: u64,
    }
    impl Message for Small {
        const TYPE_NAME: &'static str = "test::Small";
        const TOPIC: &'static str = "small";
        const VERSION: u32 = 1;
    }

    // The same layout and type name under a newer contract version.
    #[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
    #[repr(C)]
    struct SmallV2 {
        a: u64,
        b: u64,
    }
    impl Message for SmallV2 {
        const TYPE_NAME: &'static str = "test::Small";
        const TOPIC: &'static str = "small";
        const VERSION: u32 = 2;
    }

    #[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    #[repr(C)]
    struct Big {
        seq: u64,
        pixels: [u8; 1 << 20],
    }
    impl Message for Big {
        const TYPE_NAME: &'static str = "test::Big";
        const TOPIC: &'static str = "big";
    }

    /// Three frames held loaned at once.
    fn big_edge() -> Edge {
        Edge {
            topic: "big".into(),
            options: Sizing {
                max_loaned: 3,
                ..Sizing::DEFAULT
            },
        }
    }

    fn instance(tag: &str) -> String {
        format!("bustest-{tag}-{}", std::process::id())
    }

    #[test]
    fn topics_lists_an_instances_services_with_their_types_and_no_one_elses() {
        let (inst, other) = (instance("topics"), instance("topics-other"));
        let bus = Bus::open(&inst).unwrap();
        let _small = bus.publisher::<Small>().unwrap();
        let _renamed = bus
            .subscriber_on::<Big>(&Edge::of::<Big>("big_raw"))
            .unwrap();
        let elsewhere = Bus::open(&other).unwrap();
        let _not_ours = elsewhere.publisher::<Small>().unwrap();
        assert_eq!(
            topics(&inst).unwrap(),
            [
                ("big_raw".to_string(), "test::Big".to_string()),
                ("small".to_string(), "test::Small".to_string())
            ]
        );
        assert!(matches!(topics("no/such"), Err(BusError::BadInstance(_))));
    }

    #[test]
    fn newest_wins_and_trace_tracks_content() {
        let bus = Bus::open(&instance("newest")).unwrap();
        let mut p = bus.publisher::<Small>().unwrap();
        let mut s = bus.subscriber::<Small>().unwrap();
        for i in 1..=3 {
            p.publish(&Small { a: i, b: 0 }).unwrap();
        }
        let mut got = Small::default();
        assert!(s.latest_into(&mut got).unwrap());
        assert_eq!(got.a, 3);
        assert!(!s.latest_into(&mut got).unwrap(), "nothing new");
        let t1 = p.trace();
        assert_eq!(t1.sent, 3);

        // Same messages elsewhere give the same hash; a different byte changes it.
        let bus2 = Bus::open(&instance("newest2")).unwrap();
        let mut p2 = bus2.publisher::<Small>().unwrap();
        for i in 1..=3 {
            p2.publish(&Small { a: i, b: 0 }).unwrap();
        }
        assert_eq!(p2.trace(), t1);
        p2.publish(&Small { a: 4, b: 0 }).unwrap();
        let mut p3 = Bus::open(&instance("newest3"))
            .unwrap()
            .publisher::<Small>()
            .unwrap();
        for i in 1..=3 {
            p3.publish(&Small { a: i, b: 0 }).unwrap();
        }
        p3.publish(&Small { a: 4, b: 1 }).unwrap();
        assert_ne!(p2.trace().hash, p3.trace().hash);
    }

    #[test]
    fn contract_version_mismatch_is_refused_by_name() {
        let bus = Bus::open(&instance("version")).unwrap();
        let _p = bus.publisher::<Small>().unwrap();
        let err = bus
            .subscriber::<SmallV2>()
            .err()
            .expect("a v2 peer must be refused");
        let msg = err.to_string();
        assert!(msg.contains(&format!("{}/small", bus.instance())), "{msg}");
        assert!(msg.contains("version 2"), "{msg}");
    }

    #[test]
    fn instances_do_not_cross_wires() {
        let a = Bus::open(&instance("a")).unwrap();
        let b = Bus::open(&instance("b")).unwrap();
        let mut pa = a.publisher::<Small>().unwrap();
        let mut sb = b.subscriber::<Small>().unwrap();
        pa.publish(&Small { a: 1, b: 1 }).unwrap();
        let mut got = Small::default();
        assert!(!sb.latest_into(&mut got).unwrap());
    }

    #[test]
    fn large_payloads_travel_in_place_and_loans_can_be_held() {
        let bus = Bus::open(&instance("big")).unwrap();
        let mut p = bus.publisher_on::<Big>(&big_edge()).unwrap();
        let mut s = bus.subscriber_on::<Big>(&big_edge()).unwrap();
        let mut held = Vec::new();
        for i in 0..3u64 {
            let mut loan = p.loan_zeroed().unwrap();
            assert!(
                loan.payload().pixels.iter().all(|b| *b == 0),
                "loans come zeroed"
            );
            loan.payload_mut().seq = i + 1;
            loan.payload_mut().pixels[12345] = i as u8 + 10;
            held.push(loan);
        }
        for loan in held {
            p.send(loan).unwrap();
        }
        let sample = s.latest_sample().unwrap().expect("a frame");
        assert_eq!(sample.payload().seq, 3);
        assert_eq!(sample.payload().pixels[12345], 12);
    }

    #[test]
    fn nodes_are_named_after_their_instance_and_cleanup_spares_live_ones() {
        let inst = instance("named");
        let bus = Bus::open(&inst).unwrap();
        let _p = bus.publisher::<Small>().unwrap();
        let alive_named = || {
            let mut n = 0;
            Node::<ipc::Service>::list(iceoryx_config().unwrap(), |state| {
                if let NodeState::Alive(view) = state {
                    if view
                        .details()
                        .as_ref()
                        .is_some_and(|d| d.name().as_str() == node_name(&inst))
                    {
                        n += 1;
                    }
                }
                CallbackProgression::Continue
            })
            .unwrap();
            n
        };
        assert_eq!(alive_named(), 1);
        cleanup_dead_nodes();
        assert_eq!(alive_named(), 1, "a live node must survive the cleanup");
        drop(_p);
        drop(bus);
        assert_eq!(alive_named(), 0);
    }

    #[test]
    fn every_received_sample_has_its_latency_recorded_in_virtual_time() {
        let name = instance("latency");
        let bus = Bus::open(&name).unwrap();
        let mut p = bus.publisher::<Small>().unwrap();
        let run = latency::Latencies::default();
        let mut s = bus
            .subscriber_filed::<Small>(&Edge::of::<Small>(Small::TOPIC), "consumer", &run)
            .unwrap();
        doggy_sched::clock::set_virtual_now(Some(1_000_000));
        p.publish(&Small { a: 1, b: 0 }).unwrap();
        doggy_sched::clock::set_virtual_now(Some(1_250_000));
        p.publish(&Small { a: 2, b: 0 }).unwrap();
        doggy_sched::clock::set_virtual_now(Some(3_000_000));
        assert_eq!(s.drain(|_| ()).unwrap(), 2);
        assert_eq!(s.last_sent_ns(), 1_250_000);
        doggy_sched::clock::set_virtual_now(None);
        drop(s);
        let got = run.take();
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].owner, "consumer");
        let h = &got[0].histogram;
        assert_eq!(h.len(), 2);
        assert!(h.equivalent(h.min(), 1_750_000), "{}", h.min());
        assert!(h.equivalent(h.max(), 2_000_000), "{}", h.max());
        assert!(run.take().is_empty(), "taken once");
    }

    #[test]
    fn latest_value_consumers_record_the_sample_they_keep() {
        let name = instance("latest");
        let bus = Bus::open(&name).unwrap();
        let mut p = bus.publisher::<Small>().unwrap();
        let run = latency::Latencies::default();
        let mut s = bus
            .subscriber_filed::<Small>(&Edge::of::<Small>(Small::TOPIC), "", &run)
            .unwrap();
        for (t, a) in [(100, 1), (200, 2), (300, 3)] {
            doggy_sched::clock::set_virtual_now(Some(t));
            p.publish(&Small { a, b: 0 }).unwrap();
        }
        doggy_sched::clock::set_virtual_now(Some(1_000));
        let mut got = Small::default();
        assert!(s.latest_into(&mut got).unwrap());
        doggy_sched::clock::set_virtual_now(None);
        drop(s);
        let h = &run.take()[0].histogram;
        assert_eq!(h.len(), 1, "superseded samples are not receptions");
        assert_eq!(h.max(), 700, "the newest: sent at 300, taken at 1000");
    }

    #[test]
    fn a_checked_subscriber_hands_out_only_samples_that_pass_and_counts_the_rest() {
        let name = instance("checked");
        let bus = Bus::open(&name).unwrap();
        let mut p = bus.publisher::<Small>().unwrap();
        let run = latency::Latencies::default();
        let mut s = bus
            .subscriber_filed::<Small>(&Edge::of::<Small>(Small::TOPIC), "", &run)
            .unwrap()
            .checked(|m: &Small| m.b == 0);
        for (a, b) in [(1, 0), (2, 7), (3, 0), (4, 9)] {
            p.publish(&Small { a, b }).unwrap();
        }
        let mut seen = Vec::new();
        assert_eq!(s.drain(|m| seen.push(m.a)).unwrap(), 2);
        assert_eq!(seen, [1, 3], "good samples in order, bad ones skipped");
        assert_eq!(s.refused(), 2);
        // The newest is refused: a latest-value reader keeps the newest good one.
        p.publish(&Small { a: 5, b: 0 }).unwrap();
        p.publish(&Small { a: 6, b: 1 }).unwrap();
        let mut got = Small::default();
        assert!(s.latest_into(&mut got).unwrap());
        assert_eq!(got.a, 5);
        p.publish(&Small { a: 7, b: 1 }).unwrap();
        assert!(
            !s.latest_into(&mut got).unwrap(),
            "only a refused sample: nothing new"
        );
        assert_eq!(got.a, 5, "the kept value is untouched");
        drop(s);
        let got = run.take();
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].refused, 4, "the count reaches the run's collection");
        assert_eq!(
            got[0].histogram.len(),
            3,
            "refused samples are not receptions"
        );
    }

    #[test]
    fn the_stamp_is_outside_the_trace() {
        let bus = Bus::open(&instance("stamp")).unwrap();
        let mut p = bus.publisher::<Small>().unwrap();
        doggy_sched::clock::set_virtual_now(Some(5));
        p.publish(&Small { a: 1, b: 0 }).unwrap();
        doggy_sched::clock::set_virtual_now(None);
        let mut q = Bus::open(&instance("stamp2"))
            .unwrap()
            .publisher::<Small>()
            .unwrap();
        q.publish(&Small { a: 1, b: 0 }).unwrap();
        assert_eq!(
            p.trace(),
            q.trace(),
            "different send times, same bytes, same hash"
        );
    }

    #[test]
    fn bad_instance_names_are_rejected() {
        assert!(matches!(Bus::open("a/b"), Err(BusError::BadInstance(_))));
        assert!(matches!(Bus::open(""), Err(BusError::BadInstance(_))));
    }
}
