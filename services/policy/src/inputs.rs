//! Recorded policy inputs: the newest `LowState`, `Target` and `Command` at each policy
//! period, as the contract's own bytes, so `doggy-rt check --inputs FILE` can replay what a
//! robot (or the simulator) really fed the policy.
//!
//! File layout (little-endian, native `#[repr(C)]` images of the contract types):
//! `b"DOGGYIN1"`, contract version u32, `size_of` LowState / Target / Command as u32 each,
//! then records of `now_ns: u64`, `has_target: u64` (0 or 1), LowState, Target, Command.
//! A file from another contract version or another layout is refused by name.

use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use doggy_contract::{Command, LowState, Target, CONTRACT_VERSION};

/// The first eight bytes of every input log.
pub const INPUT_LOG_MAGIC: &[u8; 8] = b"DOGGYIN1";

/// One policy period's inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputRecord {
    /// Executor time when the inputs were taken, ns.
    pub now_ns: u64,
    /// Newest robot state.
    pub state: LowState,
    /// Newest target, if any had arrived.
    pub target: Option<Target>,
    /// Newest operator command.
    pub command: Command,
}

/// Why an input log could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum InputLogError {
    /// The file could not be opened, read or written.
    #[error("input log `{path}`: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// OS error.
        reason: String,
    },
    /// The file is not an input log of this contract.
    #[error("input log `{path}`: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the offending value.
        reason: String,
    },
}

fn sizes() -> [u32; 3] {
    [
        size_of::<LowState>() as u32,
        size_of::<Target>() as u32,
        size_of::<Command>() as u32,
    ]
}

const HEADER_BYTES: usize = 8 + 4 + 3 * 4;

fn record_bytes() -> usize {
    16 + size_of::<LowState>() + size_of::<Target>() + size_of::<Command>()
}

/// Appends records to a new input log.
pub struct InputLogWriter {
    out: BufWriter<std::fs::File>,
    path: PathBuf,
    records: u64,
}

impl InputLogWriter {
    /// Create (or truncate) `path` and write the header.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, InputLogError> {
        let path = path.as_ref().to_path_buf();
        let io = |e: std::io::Error| InputLogError::Io {
            path: path.clone(),
            reason: e.to_string(),
        };
        let file = std::fs::File::create(&path).map_err(io)?;
        let mut out = BufWriter::new(file);
        out.write_all(INPUT_LOG_MAGIC).map_err(io)?;
        out.write_all(&CONTRACT_VERSION.to_le_bytes()).map_err(io)?;
        for s in sizes() {
            out.write_all(&s.to_le_bytes()).map_err(io)?;
        }
        Ok(Self {
            out,
            path,
            records: 0,
        })
    }

    /// Append one record.
    pub fn append(&mut self, r: &InputRecord) -> Result<(), InputLogError> {
        let io = |e: std::io::Error| InputLogError::Io {
            path: self.path.clone(),
            reason: e.to_string(),
        };
        let target = r.target.unwrap_or_default();
        let w = &mut self.out;
        w.write_all(&r.now_ns.to_le_bytes()).map_err(io)?;
        w.write_all(&(r.target.is_some() as u64).to_le_bytes())
            .map_err(io)?;
        w.write_all(bytemuck::bytes_of(&r.state)).map_err(io)?;
        w.write_all(bytemuck::bytes_of(&target)).map_err(io)?;
        w.write_all(bytemuck::bytes_of(&r.command)).map_err(io)?;
        self.records += 1;
        Ok(())
    }

    /// Records written so far.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Flush everything to the file.
    pub fn finish(mut self) -> Result<u64, InputLogError> {
        self.out.flush().map_err(|e| InputLogError::Io {
            path: self.path.clone(),
            reason: e.to_string(),
        })?;
        Ok(self.records)
    }
}

/// Read a whole input log. Refuses another contract version or layout, and a truncated
/// record (naming its index).
pub fn read_input_log(path: impl AsRef<Path>) -> Result<Vec<InputRecord>, InputLogError> {
    let path = path.as_ref().to_path_buf();
    let mut bytes = Vec::new();
    std::fs::File::open(&path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| InputLogError::Io {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    let bad = |reason: String| InputLogError::Format {
        path: path.clone(),
        reason,
    };
    if bytes.len() < HEADER_BYTES || &bytes[..8] != INPUT_LOG_MAGIC {
        return Err(bad(
            "not a doggy-rt input log (expected the `DOGGYIN1` header; record one with `doggy-rt record-inputs`)".into(),
        ));
    }
    let u32_at =
        |at: usize| u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    let version = u32_at(8);
    if version != CONTRACT_VERSION {
        return Err(bad(format!(
            "recorded with contract version {version}, this build speaks version {CONTRACT_VERSION}"
        )));
    }
    let file_sizes = [u32_at(12), u32_at(16), u32_at(20)];
    if file_sizes != sizes() {
        return Err(bad(format!(
            "message sizes (LowState, Target, Command) are {file_sizes:?} bytes in the file but {:?} in this build",
            sizes()
        )));
    }
    let body = &bytes[HEADER_BYTES..];
    let n = record_bytes();
    if body.len() % n != 0 {
        return Err(bad(format!(
            "record {} is truncated ({} of {n} bytes)",
            body.len() / n,
            body.len() % n
        )));
    }
    let (ls, ts) = (size_of::<LowState>(), size_of::<Target>());
    let mut out = Vec::with_capacity(body.len() / n);
    for (i, rec) in body.chunks_exact(n).enumerate() {
        let now_ns = u64::from_le_bytes(rec[0..8].try_into().unwrap_or_default());
        let has_target = u64::from_le_bytes(rec[8..16].try_into().unwrap_or_default());
        if has_target > 1 {
            return Err(bad(format!(
                "record {i}: target flag is {has_target}, expected 0 or 1"
            )));
        }
        let state: LowState = bytemuck::pod_read_unaligned(&rec[16..16 + ls]);
        let target: Target = bytemuck::pod_read_unaligned(&rec[16 + ls..16 + ls + ts]);
        let command: Command = bytemuck::pod_read_unaligned(&rec[16 + ls + ts..]);
        out.push(InputRecord {
            now_ns,
            state,
            target: (has_target == 1).then_some(target),
            command,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(k: u64) -> InputRecord {
        let mut state = LowState::default();
        state.seq = k;
        state.q[3] = k as f32 * 0.1;
        let mut t = Target::default();
        t.position = [0.5, -0.1, k as f32];
        let mut command = Command::default();
        command.vx = 0.25;
        InputRecord {
            now_ns: k * 20_000_000,
            state,
            target: k.is_multiple_of(2).then_some(t),
            command,
        }
    }

    #[test]
    fn records_come_back_bit_for_bit() {
        let dir = std::env::temp_dir().join(format!("inputs-rt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.bin");
        let mut w = InputLogWriter::create(&path).unwrap();
        let recs: Vec<_> = (0..5).map(record).collect();
        for r in &recs {
            w.append(r).unwrap();
        }
        assert_eq!(w.finish().unwrap(), 5);
        assert_eq!(read_input_log(&path).unwrap(), recs);

        // Truncated: the last record loses bytes.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        let e = read_input_log(&path).unwrap_err().to_string();
        assert!(e.contains("record 4 is truncated"), "{e}");

        // Another contract version.
        let mut other = bytes.clone();
        other[8] = other[8].wrapping_add(1);
        std::fs::write(&path, &other).unwrap();
        let e = read_input_log(&path).unwrap_err().to_string();
        assert!(e.contains("contract version"), "{e}");

        // Not a log at all.
        std::fs::write(&path, b"q,dq\n1,2\n").unwrap();
        let e = read_input_log(&path).unwrap_err().to_string();
        assert!(e.contains("not a doggy-rt input log"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
