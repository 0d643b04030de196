//! Reading a recording back: typed contract messages per channel, in file order.
//!
//! A recording whose run was killed was never closed (no summary, no end magic) and ends in
//! the middle of its last chunk: it is read up to its last complete record, and
//! [`Recording::end`] says how many messages that was and where the file stopped making sense.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::json::JsonRecord;
use crate::RecordError;

/// A whole MCAP file in memory.
pub struct Recording {
    bytes: Vec<u8>,
    path: PathBuf,
}

/// How far a recording could be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadEnd {
    /// Messages read.
    pub messages: u64,
    /// Why reading stopped before the end of a properly closed file (a run that was killed:
    /// the file ends mid-record), or `None` when the file was complete.
    pub truncated: Option<String>,
}

impl std::fmt::Display for ReadEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.truncated {
            None => write!(f, "{} messages, complete", self.messages),
            Some(why) => write!(
                f,
                "{} messages up to the last complete record; the file was not closed (its run was killed?): {why}",
                self.messages
            ),
        }
    }
}

/// One decoded message with its times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<T> {
    /// MCAP log time: the bus send stamp, ns.
    pub log_ns: u64,
    /// The message.
    pub msg: T,
}

impl Recording {
    /// Read `path`.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        let bytes = std::fs::read(path).map_err(|e| RecordError::Io {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            bytes,
            path: path.to_path_buf(),
        })
    }

    /// Call `f` on every message in file order, up to the last complete record.
    fn each(
        &self,
        mut f: impl FnMut(&mcap::Message<'_>) -> Result<(), RecordError>,
    ) -> Result<ReadEnd, RecordError> {
        use enumset::EnumSet;
        let stream = mcap::MessageStream::new_with_options(
            &self.bytes,
            EnumSet::only(mcap::read::Options::IgnoreEndMagic),
        )?;
        let mut messages = 0;
        for m in stream {
            match m {
                Ok(m) => {
                    f(&m)?;
                    messages += 1;
                }
                Err(e) => {
                    return Ok(ReadEnd {
                        messages,
                        truncated: Some(e.to_string()),
                    })
                }
            }
        }
        // Everything read: complete only if the file was closed (it has its end magic).
        let closed = self.bytes.ends_with(mcap::MAGIC);
        Ok(ReadEnd {
            messages,
            truncated: (!closed).then(|| "no summary or end magic".to_string()),
        })
    }

    /// How far the file can be read: its message count, and whether it was closed.
    pub fn end(&self) -> Result<ReadEnd, RecordError> {
        self.each(|_| Ok(()))
    }

    /// Messages per channel topic (up to the last complete record: see [`Recording::end`]).
    pub fn counts(&self) -> Result<BTreeMap<String, u64>, RecordError> {
        let mut out = BTreeMap::new();
        self.each(|m| {
            *out.entry(m.channel.topic.clone()).or_default() += 1;
            Ok(())
        })?;
        Ok(out)
    }

    /// The file's `doggy-rt` metadata (instance, clock, …).
    pub fn metadata(&self) -> Result<BTreeMap<String, String>, RecordError> {
        let summary = mcap::Summary::read(&self.bytes)?;
        let Some(summary) = summary else {
            return Ok(BTreeMap::new());
        };
        for index in &summary.metadata_indexes {
            if index.name == "doggy-rt" {
                return Ok(mcap::read::metadata(&self.bytes, index)?.metadata);
            }
        }
        Ok(BTreeMap::new())
    }

    /// Every message on `topic` (e.g. `/low_state`), decoded, with its log time.
    pub fn stamped<T: JsonRecord>(&self, topic: &str) -> Result<Vec<Stamped<T>>, RecordError> {
        let mut out = Vec::new();
        self.each(|m| {
            if m.channel.topic != topic {
                return Ok(());
            }
            let v: serde_json::Value = serde_json::from_slice(&m.data).map_err(|e| {
                RecordError::Encode(format!("{}: {topic}: {e}", self.path.display()))
            })?;
            let msg = T::from_json(&v).ok_or_else(|| {
                RecordError::Encode(format!(
                    "{}: a {topic} message is not a {}",
                    self.path.display(),
                    T::SCHEMA_NAME
                ))
            })?;
            out.push(Stamped {
                log_ns: m.log_time,
                msg,
            });
            Ok(())
        })?;
        Ok(out)
    }

    /// Call `f` on every whole camera frame ([`crate::RGBD_TOPIC`], `[record] rgbd`) in file
    /// order, with its log time, until it returns `false`; the number of frames seen.
    /// Frames are decoded one at a time into `scratch` (1.5 MB each: a recording's frames
    /// are never all in memory at once).
    pub fn each_frame(
        &self,
        scratch: &mut doggy_contract::CameraFrame,
        mut f: impl FnMut(u64, &doggy_contract::CameraFrame) -> Result<bool, RecordError>,
    ) -> Result<u64, RecordError> {
        let mut n = 0;
        let mut more = true;
        self.each(|m| {
            if !more || m.channel.topic != crate::RGBD_TOPIC {
                return Ok(());
            }
            if m.channel.message_encoding != crate::RGBD_ENCODING
                || m.data.len() != std::mem::size_of::<doggy_contract::CameraFrame>()
            {
                return Err(RecordError::Encode(format!(
                    "{}: a {} message is not a doggy.CameraFrame of this contract ({} bytes, encoding {})",
                    self.path.display(),
                    crate::RGBD_TOPIC,
                    m.data.len(),
                    m.channel.message_encoding
                )));
            }
            bytemuck::bytes_of_mut(scratch).copy_from_slice(&m.data);
            n += 1;
            more = f(m.log_time, scratch)?;
            Ok(())
        })?;
        Ok(n)
    }

    /// Every JSON message on `topic` as JSON (the writer's own channels: `/tf`, `/robot`…).
    pub fn json(&self, topic: &str) -> Result<Vec<serde_json::Value>, RecordError> {
        let mut out = Vec::new();
        self.each(|m| {
            if m.channel.topic == topic {
                out.push(serde_json::from_slice(&m.data).map_err(|e| {
                    RecordError::Encode(format!("{}: {topic}: {e}", self.path.display()))
                })?);
            }
            Ok(())
        })?;
        Ok(out)
    }

    /// Every message on `topic`, decoded.
    pub fn messages<T: JsonRecord>(&self, topic: &str) -> Result<Vec<T>, RecordError> {
        Ok(self.stamped(topic)?.into_iter().map(|s| s.msg).collect())
    }
}
