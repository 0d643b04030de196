//! Lock-free state snapshots from the physics (PD) thread to readers such as the renderer.
//!
//! A seqlock built from atomics only (no `unsafe`): the single writer bumps the sequence to an
//! odd value, stores the payload words with relaxed atomics, and publishes an even sequence
//! with release ordering. A reader accepts a copy only if it saw the same even sequence before
//! and after copying. The writer never blocks and never allocates.

use std::sync::atomic::{fence, AtomicU64, Ordering};
use std::sync::Arc;

/// One consistent copy of the simulation state, enough to render the scene.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    /// Simulated time, s.
    pub time: f64,
    /// `mjData.qpos` (the model's nq values).
    pub qpos: Vec<f64>,
    /// Publication number (1 for the first snapshot, 0: none yet).
    pub seq: u64,
}

struct Shared {
    seq: AtomicU64,
    time: AtomicU64,
    qpos: Box<[AtomicU64]>,
}

/// The writing end, owned by the backend.
pub(crate) struct SnapshotWriter {
    shared: Arc<Shared>,
    count: u64,
}

/// The reading end: cheap to clone, `Send + Sync`, never blocks the writer.
#[derive(Clone)]
pub struct SnapshotReader {
    shared: Arc<Shared>,
}

impl std::fmt::Debug for SnapshotReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SnapshotReader")
            .field("nq", &self.shared.qpos.len())
            .finish()
    }
}

pub(crate) fn channel(nq: usize) -> (SnapshotWriter, SnapshotReader) {
    let shared = Arc::new(Shared {
        seq: AtomicU64::new(0),
        time: AtomicU64::new(0),
        qpos: (0..nq).map(|_| AtomicU64::new(0)).collect(),
    });
    (
        SnapshotWriter {
            shared: Arc::clone(&shared),
            count: 0,
        },
        SnapshotReader { shared },
    )
}

impl SnapshotWriter {
    /// Publish a new snapshot (wait-free, no allocation). `qpos` longer than nq is truncated.
    pub(crate) fn publish(&mut self, time: f64, qpos: &[f64]) {
        let s = self.shared.seq.load(Ordering::Relaxed);
        self.shared.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        self.shared.time.store(time.to_bits(), Ordering::Relaxed);
        for (dst, v) in self.shared.qpos.iter().zip(qpos) {
            dst.store(v.to_bits(), Ordering::Relaxed);
        }
        self.count += 1;
        self.shared.seq.store(s.wrapping_add(2), Ordering::Release);
    }
}

impl SnapshotReader {
    /// Number of qpos values in a snapshot.
    pub fn nq(&self) -> usize {
        self.shared.qpos.len()
    }

    /// Copy the newest snapshot into `dst` (resizing `dst.qpos` on first use). Returns true if
    /// a consistent snapshot was copied; false if none was published yet or the writer kept
    /// overwriting it during a few attempts (then `dst` holds no valid data: try again).
    pub fn read_into(&self, dst: &mut Snapshot) -> bool {
        if dst.qpos.len() != self.shared.qpos.len() {
            dst.qpos.resize(self.shared.qpos.len(), 0.0);
        }
        for _ in 0..16 {
            let s1 = self.shared.seq.load(Ordering::Acquire);
            if s1 == 0 {
                return false;
            }
            if s1 & 1 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let time = f64::from_bits(self.shared.time.load(Ordering::Relaxed));
            for (d, src) in dst.qpos.iter_mut().zip(self.shared.qpos.iter()) {
                *d = f64::from_bits(src.load(Ordering::Relaxed));
            }
            fence(Ordering::Acquire);
            let s2 = self.shared.seq.load(Ordering::Relaxed);
            if s1 == s2 {
                dst.time = time;
                dst.seq = s1 / 2;
                return true;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_until_first_publish_then_consistent() {
        let (mut w, r) = channel(3);
        let mut snap = Snapshot::default();
        assert!(!r.read_into(&mut snap));
        w.publish(1.5, &[1.0, 2.0, 3.0]);
        assert!(r.read_into(&mut snap));
        assert_eq!(
            snap,
            Snapshot {
                time: 1.5,
                qpos: vec![1.0, 2.0, 3.0],
                seq: 1
            }
        );
    }

    #[test]
    fn concurrent_reads_never_tear() {
        use std::sync::atomic::AtomicBool;
        let (mut w, r) = channel(64);
        w.publish(0.5, &[0.5; 64]); // something to read even before the thread runs
        let stop = Arc::new(AtomicBool::new(false));
        let stop_w = Arc::clone(&stop);
        let writer = std::thread::spawn(move || {
            let mut buf = [0.0; 64];
            let mut i = 0u32;
            while !stop_w.load(Ordering::Relaxed) {
                i = i.wrapping_add(1);
                let t = f64::from(i);
                buf.fill(t);
                w.publish(t, &buf);
            }
        });
        let mut snap = Snapshot::default();
        for _ in 0..100_000 {
            if r.read_into(&mut snap) {
                let t = snap.time;
                assert!(snap.qpos.iter().all(|v| *v == t), "torn snapshot");
            }
        }
        stop.store(true, Ordering::Relaxed);
        writer.join().expect("writer thread");
        assert!(r.read_into(&mut snap), "quiet writer: the read succeeds");
        let t = snap.time;
        assert!(t > 0.0 && snap.qpos.iter().all(|v| *v == t));
    }
}
