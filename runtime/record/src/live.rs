//! The live view's end of the writer: a Foxglove WebSocket server (the `foxglove` SDK's,
//! protocol `foxglove.sdk.v1`) with the recording's channels and schemas, so the
//! Foxglove app shows a running robot exactly as it shows its MCAP recording.
//!
//! The server runs on a tokio runtime of its own with one worker thread, pinned where the
//! writer is and niced like it; every client has a bounded backlog in the SDK (the oldest
//! message goes when it is full), so a slow or stalled viewer never reaches back into the
//! run. A channel nobody subscribes to costs nothing: the writer asks [`LiveServer::wants`]
//! before it encodes a message.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};

use crate::RecordError;

/// Messages each client may have queued before the oldest is dropped.
pub const CLIENT_BACKLOG: usize = 4096;

/// How long a finished live view keeps serving connected clients their last messages.
const LINGER: std::time::Duration = std::time::Duration::from_millis(300);

pub(crate) struct LiveServer {
    // Field order is drop order: channels and server before the runtime they run on.
    channels: Vec<Arc<RawChannel>>,
    latch: Arc<Latch>,
    server: Option<WebSocketServerHandle>,
    context: Arc<Context>,
    runtime: Option<tokio::runtime::Runtime>,
    addr: SocketAddr,
}

// Why channels are advertised before the server listens: the SDK (0.30) sends a channel's
// advertisement to a connected client before it records the channel as advertised to that
// client, so a client that subscribes at once may be told "unknown channel" and never get
// its messages (seen in CI on a loaded machine: no image reached the viewer). Channels that
// exist when a client connects are advertised before the SDK reads anything from it.

/// Messages that do not change during a run (the robot's meshes), sent to each client when
/// it subscribes to their channel, stamped with the newest log time sent so far.
#[derive(Default)]
struct Latch {
    messages: Vec<(Arc<RawChannel>, Vec<u8>)>,
    last_log_ns: AtomicU64,
}

impl ServerListener for Latch {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        for (c, message) in &self.messages {
            if c.id() == channel.id() {
                // Queued on this client's backlog like any message: the SDK's task sends it.
                c.log_with_meta_to_sink(
                    message,
                    PartialMetadata {
                        log_time: Some(self.last_log_ns.load(Ordering::Relaxed)),
                    },
                    client.sink_id(),
                );
            }
        }
    }
}

fn io(addr: SocketAddr, reason: impl std::fmt::Display) -> RecordError {
    RecordError::Io {
        path: format!("ws://{addr}").into(),
        reason: reason.to_string(),
    }
}

impl LiveServer {
    /// Prepare to serve on `addr`: the runtime and the channels' context; nothing listens
    /// until [`LiveServer::listen`].
    pub(crate) fn new(addr: SocketAddr, core: Option<usize>) -> Result<Self, RecordError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .max_blocking_threads(1)
            .thread_name("foxglove-ws")
            .enable_all()
            .on_thread_start(move || {
                if let Some(id) = core {
                    core_affinity::set_for_current(core_affinity::CoreId { id });
                }
                // SAFETY: setpriority on the calling thread; it touches no memory.
                unsafe {
                    libc::setpriority(libc::PRIO_PROCESS, 0, 10);
                }
            })
            .build()
            .map_err(|e| io(addr, format!("cannot start the live view's runtime: {e}")))?;
        Ok(Self {
            channels: Vec::new(),
            latch: Arc::new(Latch::default()),
            server: None,
            context: Context::new(),
            runtime: Some(runtime),
            addr,
        })
    }

    /// Start accepting clients (port 0: any free port; [`LiveServer::addr`] tells which).
    pub(crate) fn listen(&mut self) -> Result<(), RecordError> {
        let addr = self.addr;
        let runtime = self
            .runtime
            .as_ref()
            .ok_or_else(|| io(addr, "the live view has finished"))?;
        let server = self
            .context
            .websocket_server()
            .name("doggy-rt")
            .bind(addr.ip().to_string(), addr.port())
            .message_backlog_size(CLIENT_BACKLOG)
            .listener(self.latch.clone())
            .tokio_runtime(runtime.handle())
            .start_blocking()
            .map_err(|e| io(addr, format!("cannot serve the live view: {e}")))?;
        self.addr = SocketAddr::new(addr.ip(), server.port());
        self.server = Some(server);
        Ok(())
    }

    /// The address it serves on (after [`LiveServer::listen`], with the port it got).
    pub(crate) fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Advertise a channel (JSON messages, a JSON Schema), returning its index.
    pub(crate) fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: Vec<u8>,
    ) -> Result<u16, RecordError> {
        let channel = self
            .context
            .channel_builder(topic)
            .message_encoding("json")
            .schema(Schema::new(schema_name, "jsonschema", schema))
            .build_raw()
            .map_err(|e| io(self.addr, format!("channel {topic}: {e}")))?;
        self.channels.push(channel);
        u16::try_from(self.channels.len() - 1).map_err(|_| io(self.addr, "too many channels"))
    }

    /// Advertise a channel whose one message, `message`, each client gets when it subscribes
    /// (before [`LiveServer::listen`]).
    pub(crate) fn add_latched_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: Vec<u8>,
        message: Vec<u8>,
    ) -> Result<(), RecordError> {
        let id = self.add_channel(topic, schema_name, schema)?;
        let channel = self.channels[usize::from(id)].clone();
        Arc::get_mut(&mut self.latch)
            .ok_or_else(|| {
                io(
                    self.addr,
                    "latched channels are added before the server listens",
                )
            })?
            .messages
            .push((channel, message));
        Ok(())
    }

    /// True when a client is subscribed to channel `id`.
    pub(crate) fn wants(&self, id: u16) -> bool {
        self.channels
            .get(usize::from(id))
            .is_some_and(|c| c.has_sinks())
    }

    /// Send one message on channel `id`, stamped `log_ns`.
    pub(crate) fn log(&self, id: u16, log_ns: u64, data: &[u8]) {
        self.latch.last_log_ns.fetch_max(log_ns, Ordering::Relaxed);
        if let Some(c) = self.channels.get(usize::from(id)) {
            c.log_with_meta(
                data,
                PartialMetadata {
                    log_time: Some(log_ns),
                },
            );
        }
    }

    /// Stop serving: clients are disconnected, the runtime's thread ends.
    pub(crate) fn finish(&mut self) {
        if self.server.as_ref().is_some_and(|s| s.client_count() > 0) {
            // The SDK's stop does not flush what its clients' queues still hold: give them
            // a moment to take the run's last messages.
            std::thread::sleep(LINGER);
        }
        for c in self.channels.drain(..) {
            c.close();
        }
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(std::time::Duration::from_secs(1));
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.finish();
    }
}
