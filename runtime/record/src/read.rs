//! Reading a recording back: typed contract messages per channel, in file order.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::json::JsonRecord;
use crate::RecordError;

/// A whole MCAP file in memory.
pub struct Recording {
    bytes: Vec<u8>,
    path: PathBuf,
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

    /// Messages per channel topic.
    pub fn counts(&self) -> Result<BTreeMap<String, u64>, RecordError> {
        let mut out = BTreeMap::new();
        for m in mcap::MessageStream::new(&self.bytes)? {
            *out.entry(m?.channel.topic.clone()).or_default() += 1;
        }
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
        for m in mcap::MessageStream::new(&self.bytes)? {
            let m = m?;
            if m.channel.topic != topic {
                continue;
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
        }
        Ok(out)
    }

    /// Every message on `topic`, decoded.
    pub fn messages<T: JsonRecord>(&self, topic: &str) -> Result<Vec<T>, RecordError> {
        Ok(self.stamped(topic)?.into_iter().map(|s| s.msg).collect())
    }
}
