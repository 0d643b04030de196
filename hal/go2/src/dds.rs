//! CycloneDDS 0.10 (Debian's `libddsc`, the SDK's own version) through a narrow FFI.
//!
//! The C types and topic descriptors come from `idlc` at build time; the Rust structs of
//! [`crate::wire`] have the same layout (tested), so a sample is written from and taken into
//! Rust memory directly, without copies or allocation.
//!
//! Discovery: on `lo` (the simulator convention) multicast is usually unavailable, so the
//! participant uses unicast discovery to 127.0.0.1 with automatic participant indices;
//! on any other interface it uses Cyclone's defaults (SPDP multicast), as the SDK does.

use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::marker::PhantomData;
use std::sync::Arc;

use crate::wire::{LowCmd, LowState, WirelessController};

pub(crate) type Entity = i32;

extern "C" {
    fn dds_create_domain(domain: u32, config: *const c_char) -> Entity;
    fn dds_create_participant(domain: u32, qos: *const c_void, listener: *const c_void) -> Entity;
    fn dds_delete(entity: Entity) -> i32;
    fn dds_write(writer: Entity, data: *const c_void) -> i32;
    fn dds_strretcode(rc: i32) -> *const c_char;
    fn doggy_go2_topic(participant: Entity, kind: c_int, name: *const c_char) -> Entity;
    fn doggy_go2_reader(participant: Entity, topic: Entity, depth: i32) -> Entity;
    fn doggy_go2_writer(participant: Entity, topic: Entity) -> Entity;
    fn doggy_go2_take_one(reader: Entity, sample: *mut c_void) -> i32;
    fn doggy_go2_matched_publications(reader: Entity) -> i32;
    fn doggy_go2_matched_subscriptions(writer: Entity) -> i32;
    fn doggy_go2_layout(which: c_int) -> usize;
    pub(crate) fn doggy_go2_request_write(
        writer: Entity,
        head: *const crate::rpc::RpcHead,
        parameter: *const c_char,
    ) -> i32;
    pub(crate) fn doggy_go2_response_write(
        writer: Entity,
        head: *const crate::rpc::RpcHead,
        data: *const c_char,
    ) -> i32;
    pub(crate) fn doggy_go2_rpc_take(
        reader: Entity,
        kind: c_int,
        head: *mut crate::rpc::RpcHead,
        text: *mut c_char,
        cap: u32,
        len: *mut u32,
        binary_len: *mut u32,
    ) -> i32;
}

/// The layout of the idlc-generated C structs (`which` as in `src/shim.c`), for tests.
pub fn c_layout(which: i32) -> usize {
    // SAFETY: a pure function of a constant table.
    unsafe { doggy_go2_layout(which) }
}

/// A DDS operation that failed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum DdsError {
    /// The network interface does not exist on this machine.
    #[error("network interface `{name}` does not exist (this machine has: {available})")]
    NoSuchInterface {
        /// Requested name.
        name: String,
        /// Interfaces found in /sys/class/net.
        available: String,
    },
    /// A name contained a NUL byte.
    #[error("invalid name {0:?}")]
    BadName(String),
    /// Cyclone returned an error code.
    #[error("{what} failed: {message} ({code})")]
    Cyclone {
        /// What was being done.
        what: String,
        /// `dds_strretcode`.
        message: String,
        /// The return code.
        code: i32,
    },
}

pub(crate) fn check(rc: i32, what: impl FnOnce() -> String) -> Result<i32, DdsError> {
    if rc >= 0 {
        return Ok(rc);
    }
    // SAFETY: dds_strretcode returns a static string for any code.
    let message = unsafe { CStr::from_ptr(dds_strretcode(rc)) }
        .to_string_lossy()
        .into_owned();
    Err(DdsError::Cyclone {
        what: what(),
        message,
        code: rc,
    })
}

/// Where to talk: DDS domain and network interface.
#[derive(Debug, Clone, PartialEq)]
pub struct DdsConfig {
    /// Domain id (robot: 0; simulators: 1).
    pub domain: u32,
    /// Network interface (robot: the Ethernet port wired to it; simulator: `lo`).
    pub interface: String,
}

/// Network interfaces of this machine.
pub fn interfaces() -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir("/sys/class/net")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

impl DdsConfig {
    /// The Cyclone XML configuration for this interface.
    pub fn xml(&self) -> String {
        let iface = xml_escape(&self.interface);
        if self.interface == "lo" {
            format!(
                "<CycloneDDS><Domain id=\"any\"><General><Interfaces>\
                 <NetworkInterface name=\"{iface}\"/></Interfaces>\
                 <AllowMulticast>false</AllowMulticast></General>\
                 <Discovery><ParticipantIndex>auto</ParticipantIndex>\
                 <MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>\
                 <Peers><Peer address=\"127.0.0.1\"/></Peers></Discovery>\
                 </Domain></CycloneDDS>"
            )
        } else {
            format!(
                "<CycloneDDS><Domain id=\"any\"><General><Interfaces>\
                 <NetworkInterface name=\"{iface}\" priority=\"default\" multicast=\"default\"/>\
                 </Interfaces></General></Domain></CycloneDDS>"
            )
        }
    }

    /// Fails with [`DdsError::NoSuchInterface`] if the interface does not exist.
    pub fn check_interface(&self) -> Result<(), DdsError> {
        let c = CString::new(self.interface.as_str())
            .map_err(|_| DdsError::BadName(self.interface.clone()))?;
        // SAFETY: a valid C string.
        if unsafe { libc::if_nametoindex(c.as_ptr()) } == 0 {
            return Err(DdsError::NoSuchInterface {
                name: self.interface.clone(),
                available: interfaces().join(", "),
            });
        }
        Ok(())
    }
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

struct Inner {
    participant: Entity,
    domain: Option<Entity>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        // SAFETY: entities we created; deleting a participant deletes its readers/writers.
        unsafe {
            dds_delete(self.participant);
            if let Some(d) = self.domain {
                dds_delete(d);
            }
        }
    }
}

/// A DDS participant on one domain and interface. Cyclone entities are thread-safe.
#[derive(Clone)]
pub struct Participant {
    inner: Arc<Inner>,
    config: DdsConfig,
}

// SAFETY: Cyclone's API is thread-safe; the entity ids are plain handles.
unsafe impl Send for Participant {}
// SAFETY: as above.
unsafe impl Sync for Participant {}

impl Participant {
    /// Create the domain (with [`DdsConfig::xml`]) and a participant on it.
    pub fn new(config: &DdsConfig) -> Result<Participant, DdsError> {
        config.check_interface()?;
        let xml = CString::new(config.xml()).map_err(|_| DdsError::BadName(config.xml()))?;
        // SAFETY: valid C string; Cyclone copies the configuration.
        let d = unsafe { dds_create_domain(config.domain, xml.as_ptr()) };
        // A domain already created in this process (PRECONDITION_NOT_MET, -4) is reused.
        let domain = if d == -4 {
            None
        } else {
            Some(check(d, || {
                format!(
                    "creating DDS domain {} on `{}`",
                    config.domain, config.interface
                )
            })?)
        };
        // SAFETY: null QoS and listener are allowed.
        let p =
            unsafe { dds_create_participant(config.domain, std::ptr::null(), std::ptr::null()) };
        let inner = match check(p, || {
            format!(
                "creating a DDS participant on domain {} (`{}`)",
                config.domain, config.interface
            )
        }) {
            Ok(participant) => Inner {
                participant,
                domain,
            },
            Err(e) => {
                if let Some(d) = domain {
                    // SAFETY: our entity.
                    unsafe { dds_delete(d) };
                }
                return Err(e);
            }
        };
        Ok(Participant {
            inner: Arc::new(inner),
            config: config.clone(),
        })
    }

    /// The domain and interface.
    pub fn config(&self) -> &DdsConfig {
        &self.config
    }

    fn topic<T: DdsType>(&self, name: &str) -> Result<Entity, DdsError> {
        self.topic_of(T::KIND, T::TYPE_NAME, name)
    }

    fn topic_of(&self, kind: c_int, type_name: &str, name: &str) -> Result<Entity, DdsError> {
        let c = CString::new(name).map_err(|_| DdsError::BadName(name.into()))?;
        // SAFETY: valid participant and C string.
        let t = unsafe { doggy_go2_topic(self.inner.participant, kind, c.as_ptr()) };
        check(t, || format!("creating topic {name} ({type_name})"))
    }

    /// A writer (reliable, keep last 1) or best-effort reader (keep last `depth`) of the
    /// descriptor `kind` on topic `name`, for types that are not plain memory (the RPC's).
    pub(crate) fn endpoint(
        &self,
        kind: c_int,
        type_name: &str,
        name: &str,
        reader_depth: Option<i32>,
    ) -> Result<Endpoint, DdsError> {
        let t = self.topic_of(kind, type_name, name)?;
        // SAFETY: valid entities.
        let e = unsafe {
            match reader_depth {
                Some(d) => doggy_go2_reader(self.inner.participant, t, d.max(1)),
                None => doggy_go2_writer(self.inner.participant, t),
            }
        };
        let entity = check(e, || format!("creating an endpoint on {name}"))?;
        Ok(Endpoint {
            entity,
            topic: name.to_string(),
            _p: self.inner.clone(),
        })
    }

    /// A writer of `T` on topic `name`.
    pub fn writer<T: DdsType>(&self, name: &str) -> Result<Writer<T>, DdsError> {
        let t = self.topic::<T>(name)?;
        // SAFETY: valid entities.
        let w = unsafe { doggy_go2_writer(self.inner.participant, t) };
        let entity = check(w, || format!("creating a writer on {name}"))?;
        Ok(Writer {
            entity,
            topic: name.to_string(),
            _p: self.inner.clone(),
            _t: PhantomData,
        })
    }

    /// A best-effort reader of `T` on topic `name`, keeping the newest `depth` samples.
    pub fn reader<T: DdsType>(&self, name: &str, depth: i32) -> Result<Reader<T>, DdsError> {
        let t = self.topic::<T>(name)?;
        // SAFETY: valid entities.
        let r = unsafe { doggy_go2_reader(self.inner.participant, t, depth.max(1)) };
        let entity = check(r, || format!("creating a reader on {name}"))?;
        Ok(Reader {
            entity,
            topic: name.to_string(),
            _p: self.inner.clone(),
            _t: PhantomData,
        })
    }
}

/// A reader or writer of a type that is not plain memory; the participant stays alive with it.
pub(crate) struct Endpoint {
    pub(crate) entity: Entity,
    pub(crate) topic: String,
    _p: Arc<Inner>,
}

impl Endpoint {
    /// Matched writers (of a reader) or readers (of a writer).
    pub(crate) fn matched(&self, reader: bool) -> i32 {
        // SAFETY: valid entity of the stated kind.
        unsafe {
            if reader {
                doggy_go2_matched_publications(self.entity)
            } else {
                doggy_go2_matched_subscriptions(self.entity)
            }
        }
    }
}

/// A message type with an idlc topic descriptor.
pub trait DdsType: bytemuck::Pod {
    /// Index in the shim's descriptor table.
    const KIND: c_int;
    /// The DDS type name.
    const TYPE_NAME: &'static str;
}

impl DdsType for LowCmd {
    const KIND: c_int = 0;
    const TYPE_NAME: &'static str = "unitree_go::msg::dds_::LowCmd_";
}
impl DdsType for LowState {
    const KIND: c_int = 1;
    const TYPE_NAME: &'static str = "unitree_go::msg::dds_::LowState_";
}
impl DdsType for WirelessController {
    const KIND: c_int = 2;
    const TYPE_NAME: &'static str = "unitree_go::msg::dds_::WirelessController_";
}

/// Writes samples of `T`.
pub struct Writer<T: DdsType> {
    entity: Entity,
    topic: String,
    _p: Arc<Inner>,
    _t: PhantomData<fn(T)>,
}

// SAFETY: Cyclone writers may be used from any thread.
unsafe impl<T: DdsType> Send for Writer<T> {}

impl<T: DdsType> Writer<T> {
    /// Publish one sample. Allocation-free on our side.
    pub fn write(&self, sample: &T) -> Result<(), DdsError> {
        // SAFETY: `sample` has the C layout of the topic's type and holds no pointers.
        let rc = unsafe { dds_write(self.entity, (sample as *const T).cast()) };
        check(rc, || format!("writing on {}", self.topic)).map(|_| ())
    }

    /// Number of readers currently matched.
    pub fn matched(&self) -> i32 {
        // SAFETY: valid writer.
        unsafe { doggy_go2_matched_subscriptions(self.entity) }
    }

    /// Topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }
}

/// Takes samples of `T`.
pub struct Reader<T: DdsType> {
    entity: Entity,
    topic: String,
    _p: Arc<Inner>,
    _t: PhantomData<fn() -> T>,
}

// SAFETY: Cyclone readers may be used from any thread.
unsafe impl<T: DdsType> Send for Reader<T> {}

impl<T: DdsType> Reader<T> {
    /// Take the oldest waiting sample into `dst`; false when none is waiting.
    pub fn take(&self, dst: &mut T) -> Result<bool, DdsError> {
        // SAFETY: `dst` has the C layout of the type and holds no pointers, so Cyclone
        // deserialises into it in place.
        let rc = unsafe { doggy_go2_take_one(self.entity, (dst as *mut T).cast()) };
        check(rc, || format!("taking from {}", self.topic)).map(|n| n > 0)
    }

    /// Number of writers currently matched.
    pub fn matched(&self) -> i32 {
        // SAFETY: valid reader.
        unsafe { doggy_go2_matched_publications(self.entity) }
    }

    /// Topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    use crate::wire::*;

    #[test]
    fn rust_structs_have_the_idlc_c_layout() {
        let cases: &[(i32, usize)] = &[
            (0, size_of::<LowCmd>()),
            (1, offset_of!(LowCmd, bandwidth)),
            (2, offset_of!(LowCmd, motor_cmd)),
            (3, offset_of!(LowCmd, bms_cmd)),
            (4, offset_of!(LowCmd, wireless_remote)),
            (5, offset_of!(LowCmd, led)),
            (6, offset_of!(LowCmd, fan)),
            (7, offset_of!(LowCmd, gpio)),
            (8, offset_of!(LowCmd, reserve)),
            (9, offset_of!(LowCmd, crc)),
            (10, size_of::<MotorCmd>()),
            (11, offset_of!(MotorCmd, q)),
            (12, offset_of!(MotorCmd, reserve)),
            (20, size_of::<LowState>()),
            (21, offset_of!(LowState, imu_state)),
            (22, offset_of!(LowState, motor_state)),
            (23, offset_of!(LowState, bms_state)),
            (24, offset_of!(LowState, foot_force)),
            (25, offset_of!(LowState, foot_force_est)),
            (26, offset_of!(LowState, tick)),
            (27, offset_of!(LowState, wireless_remote)),
            (28, offset_of!(LowState, bit_flag)),
            (29, offset_of!(LowState, adc_reel)),
            (30, offset_of!(LowState, temperature_ntc1)),
            (31, offset_of!(LowState, power_v)),
            (32, offset_of!(LowState, fan_frequency)),
            (33, offset_of!(LowState, reserve)),
            (34, offset_of!(LowState, crc)),
            (35, size_of::<MotorState>()),
            (36, offset_of!(MotorState, temperature)),
            (37, offset_of!(MotorState, lost)),
            (38, size_of::<ImuState>()),
            (39, offset_of!(ImuState, temperature)),
            (40, size_of::<BmsState>()),
            (41, offset_of!(BmsState, current)),
            (42, offset_of!(BmsState, cell_vol)),
            (50, size_of::<WirelessController>()),
            (51, offset_of!(WirelessController, keys)),
            (60, size_of::<crate::rpc::RpcHead>()),
        ];
        for &(which, rust) in cases {
            assert_eq!(c_layout(which), rust, "layout entry {which}");
        }
        // The facts' numbers.
        assert_eq!(c_layout(0), 812);
        assert_eq!(c_layout(2), 24);
        assert_eq!(c_layout(9), 808);
        assert_eq!(c_layout(20), 1180);
    }

    #[test]
    fn a_missing_interface_is_a_clear_error() {
        let err = Participant::new(&DdsConfig {
            domain: 37,
            interface: "nosuchif0".into(),
        })
        .err()
        .expect("must fail")
        .to_string();
        assert!(err.contains("nosuchif0") && err.contains("lo"), "{err}");
    }

    #[test]
    fn loopback_round_trip_in_one_process() {
        let p = Participant::new(&DdsConfig {
            domain: 38,
            interface: "lo".into(),
        })
        .unwrap();
        let w = p.writer::<LowCmd>("rt/test_lowcmd").unwrap();
        let r = p.reader::<LowCmd>("rt/test_lowcmd", 4).unwrap();
        let mut cmd = LowCmd::new();
        cmd.motor_cmd[2].kp = 12.5;
        cmd.reserve = 99;
        cmd.seal();
        let mut got = LowCmd::new();
        let mut ok = false;
        for _ in 0..200 {
            w.write(&cmd).unwrap();
            std::thread::sleep(std::time::Duration::from_millis(10));
            if r.take(&mut got).unwrap() {
                ok = true;
                break;
            }
        }
        assert!(ok, "no sample came back");
        assert_eq!(got.motor_cmd[2].kp, 12.5);
        assert_eq!(got.reserve, 99);
        assert!(got.crc_ok());
    }
}
