//! unitree_sdk2's request/response calls over DDS: a service `S` listens on
//! `rt/api/S/request` (`unitree_api::msg::dds_::Request_`) and answers on `rt/api/S/response`
//! (`Response_`); a response carries the request's identity (`id`, `api_id`), a status code
//! (0 = success) and a JSON text. Written from the SDK's public IDL and channel names (see
//! `idl/unitree_api.idl`); no SDK code.
//!
//! [`Client`] is the calling side (doggy-rt asking the robot's motion switcher); [`Server`]
//! the answering side (the emulator, `doggy-rt go2-sim`). Both copy the text out of Cyclone's
//! loaned sample in the C shim: these calls happen at start-up, never on the PD hot path.

use std::ffi::{c_char, CString};
use std::time::{Duration, Instant};

use crate::dds::{check, DdsError, Endpoint, Participant};

/// Descriptor kinds of `src/shim.c`.
const KIND_REQUEST: i32 = 3;
const KIND_RESPONSE: i32 = 4;
/// Longest text taken from a sample; longer texts are cut (and their full length reported).
const TEXT_CAP: usize = 4096;

/// The header fields both directions carry, as the C shim passes them.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RpcHead {
    /// Request identity: chosen by the caller, echoed by the answer.
    pub id: i64,
    /// Which call (`api_id`).
    pub api_id: i64,
    /// Lease id (0: no lease).
    pub lease: i64,
    /// Request priority.
    pub priority: i32,
    /// Response status (0: success).
    pub code: i32,
    /// 1: the caller wants no answer.
    pub noreply: u8,
    _pad: [u8; 7],
}

/// One request as the service sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    /// Identity and policy.
    pub head: RpcHead,
    /// The JSON parameter.
    pub parameter: String,
    /// Bytes in the binary field (not copied).
    pub binary_len: u32,
}

/// One answer as the caller sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Response {
    /// Identity (of the request answered) and status code.
    pub head: RpcHead,
    /// The JSON data.
    pub data: String,
    /// Bytes in the binary field (not copied).
    pub binary_len: u32,
}

/// A call that did not get its answer.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RpcError {
    /// DDS failed underneath.
    #[error(transparent)]
    Dds(#[from] DdsError),
    /// No answer in time.
    #[error("no answer from `{service}` to api {api_id} within {waited_s:.1} s ({why})")]
    Timeout {
        /// Service name.
        service: String,
        /// The call.
        api_id: i64,
        /// How long it waited, s.
        waited_s: f64,
        /// Whether anybody was listening.
        why: &'static str,
    },
}

/// `rt/api/<service>/request` and `.../response`.
pub fn topics(service: &str) -> (String, String) {
    (
        format!("rt/api/{service}/request"),
        format!("rt/api/{service}/response"),
    )
}

fn take(reader: &Endpoint, kind: i32) -> Result<Option<(RpcHead, String, u32)>, DdsError> {
    let mut head = RpcHead::default();
    let mut text = vec![0u8; TEXT_CAP];
    let (mut len, mut binary_len) = (0u32, 0u32);
    // SAFETY: `head` has the C struct's layout (tested in dds::tests); `text` holds TEXT_CAP
    // bytes; the shim copies out of the loan and returns it before returning.
    let rc = unsafe {
        crate::dds::doggy_go2_rpc_take(
            reader.entity,
            kind,
            &mut head,
            text.as_mut_ptr().cast::<c_char>(),
            TEXT_CAP as u32,
            &mut len,
            &mut binary_len,
        )
    };
    if check(rc, || format!("taking from {}", reader.topic))? == 0 {
        return Ok(None);
    }
    let n = text.iter().position(|&b| b == 0).unwrap_or(TEXT_CAP);
    text.truncate(n);
    Ok(Some((
        head,
        String::from_utf8_lossy(&text).into_owned(),
        binary_len,
    )))
}

/// The calling side of a service.
pub struct Client {
    service: String,
    requests: Endpoint,
    responses: Endpoint,
    next_id: i64,
}

impl Client {
    /// Open `rt/api/<service>/request` (writer) and `.../response` (reader).
    pub fn new(participant: &Participant, service: &str) -> Result<Client, DdsError> {
        let (req, resp) = topics(service);
        Ok(Client {
            service: service.to_string(),
            requests: participant.endpoint(
                KIND_REQUEST,
                "unitree_api::msg::dds_::Request_",
                &req,
                None,
            )?,
            responses: participant.endpoint(
                KIND_RESPONSE,
                "unitree_api::msg::dds_::Response_",
                &resp,
                Some(16),
            )?,
            // The SDK numbers requests with a monotonic clock in ns; any unique number works.
            next_id: i64::from(std::process::id()) << 32,
        })
    }

    /// The service's name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// True once a service reads our requests and publishes answers we read.
    pub fn connected(&self) -> bool {
        self.requests.matched(false) > 0 && self.responses.matched(true) > 0
    }

    /// Send one request; its identity id.
    pub fn send(&mut self, api_id: i64, parameter: &str) -> Result<i64, DdsError> {
        self.next_id += 1;
        let head = RpcHead {
            id: self.next_id,
            api_id,
            ..RpcHead::default()
        };
        let p = CString::new(parameter).map_err(|_| DdsError::BadName(parameter.into()))?;
        // SAFETY: valid writer of Request_, a valid header and C string (copied by Cyclone).
        let rc =
            unsafe { crate::dds::doggy_go2_request_write(self.requests.entity, &head, p.as_ptr()) };
        check(rc, || format!("writing on {}", self.requests.topic))?;
        Ok(head.id)
    }

    /// The oldest waiting answer, whichever request it answers.
    pub fn take(&mut self) -> Result<Option<Response>, DdsError> {
        Ok(
            take(&self.responses, KIND_RESPONSE)?.map(|(head, data, binary_len)| Response {
                head,
                data,
                binary_len,
            }),
        )
    }

    /// Call `api_id` with a JSON `parameter` and wait up to `timeout` for its answer
    /// (discovery included: the request goes out once the service is matched). Answers to
    /// other requests are dropped.
    pub fn call(
        &mut self,
        api_id: i64,
        parameter: &str,
        timeout: Duration,
    ) -> Result<Response, RpcError> {
        let start = Instant::now();
        let service = self.service.clone();
        let timed_out = |why| RpcError::Timeout {
            service: service.clone(),
            api_id,
            waited_s: start.elapsed().as_secs_f64(),
            why,
        };
        while !self.connected() {
            if start.elapsed() >= timeout {
                return Err(timed_out("no such service matched on this domain"));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // A freshly matched reader may not yet be known on the far side: resend every 0.5 s.
        let mut id = self.send(api_id, parameter)?;
        let mut sent = Instant::now();
        loop {
            while let Some(r) = self.take()? {
                if r.head.id == id && r.head.api_id == api_id {
                    return Ok(r);
                }
            }
            if start.elapsed() >= timeout {
                return Err(timed_out("the service is matched but did not answer"));
            }
            if sent.elapsed() >= Duration::from_millis(500) {
                id = self.send(api_id, parameter)?;
                sent = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

/// The answering side of a service.
pub struct Server {
    requests: Endpoint,
    responses: Endpoint,
}

impl Server {
    /// Open `rt/api/<service>/request` (reader) and `.../response` (writer).
    pub fn new(participant: &Participant, service: &str) -> Result<Server, DdsError> {
        let (req, resp) = topics(service);
        Ok(Server {
            requests: participant.endpoint(
                KIND_REQUEST,
                "unitree_api::msg::dds_::Request_",
                &req,
                Some(16),
            )?,
            responses: participant.endpoint(
                KIND_RESPONSE,
                "unitree_api::msg::dds_::Response_",
                &resp,
                None,
            )?,
        })
    }

    /// The oldest waiting request.
    pub fn take(&mut self) -> Result<Option<Request>, DdsError> {
        Ok(
            take(&self.requests, KIND_REQUEST)?.map(|(head, parameter, binary_len)| Request {
                head,
                parameter,
                binary_len,
            }),
        )
    }

    /// Answer `request` with `code` and a JSON `data` (nothing if it asked for no reply).
    pub fn reply(&mut self, request: &Request, code: i32, data: &str) -> Result<(), DdsError> {
        if request.head.noreply != 0 {
            return Ok(());
        }
        let head = RpcHead {
            code,
            ..request.head
        };
        let d = CString::new(data).map_err(|_| DdsError::BadName(data.into()))?;
        // SAFETY: valid writer of Response_, a valid header and C string (copied by Cyclone).
        let rc = unsafe {
            crate::dds::doggy_go2_response_write(self.responses.entity, &head, d.as_ptr())
        };
        check(rc, || format!("writing on {}", self.responses.topic)).map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dds::DdsConfig;

    #[test]
    fn a_call_gets_its_own_answer_over_lo() {
        let p = Participant::new(&DdsConfig {
            domain: 46,
            interface: "lo".into(),
        })
        .unwrap();
        let mut server = Server::new(&p, "echo_test").unwrap();
        let mut client = Client::new(&p, "echo_test").unwrap();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let t = std::thread::spawn(move || {
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                while let Some(r) = server.take().unwrap() {
                    let data = format!("{{\"api\":{},\"got\":{}}}", r.head.api_id, r.parameter);
                    server.reply(&r, 7, &data).unwrap();
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        let r = client
            .call(1001, "{\"x\":1}", Duration::from_secs(20))
            .unwrap();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        t.join().unwrap();
        assert_eq!((r.head.api_id, r.head.code), (1001, 7));
        assert_eq!(r.data, "{\"api\":1001,\"got\":{\"x\":1}}");
    }

    #[test]
    fn nobody_answering_is_a_timeout_that_says_so() {
        let p = Participant::new(&DdsConfig {
            domain: 47,
            interface: "lo".into(),
        })
        .unwrap();
        let mut client = Client::new(&p, "nobody_test").unwrap();
        let e = client
            .call(1001, "{}", Duration::from_millis(200))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("nobody_test") && e.contains("no such service"),
            "{e}"
        );
    }
}
