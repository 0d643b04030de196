//! A run's named summaries: the one place tasks and backends hand over what they measured
//! when they end (the monitor's robot summary, the recording's losses, the Go2's link
//! statistics, the simulator's physics time, every publisher's trace, every task's drift),
//! and where the run's outcome is read from. One board per run (or per isolated child), a
//! clone in every task's wrapper: no process-wide state, so two runs in one process (eval's
//! parallel trials) never mix. Its lock is taken only when something is handed over or
//! read — at the end of a task, never per tick.
//!
//! ```
//! use doggy_observe::Summaries;
//! let run = Summaries::default();
//! run.put("physics_wall_ns", 1_500_u64);
//! run.extend("traces", vec![("low_state", 3_u64)]);
//! run.extend("traces", vec![("target", 1_u64)]);
//! assert_eq!(run.take::<u64>("physics_wall_ns"), Some(1_500));
//! assert_eq!(run.take::<Vec<(&str, u64)>>("traces").unwrap().len(), 2);
//! assert_eq!(run.take::<u64>("physics_wall_ns"), None, "taken once");
//! ```

use std::any::Any;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

/// The summaries of one run, by name. Cheap to clone: every clone is the one board.
#[derive(Clone, Default)]
pub struct Summaries(Arc<Mutex<BTreeMap<String, Box<dyn Any + Send>>>>);

impl std::fmt::Debug for Summaries {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.names()).finish()
    }
}

impl Summaries {
    fn board(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, Box<dyn Any + Send>>> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Hand over `value` as summary `name` (replacing one of that name).
    pub fn put<T: Any + Send>(&self, name: &str, value: T) {
        self.board().insert(name.to_string(), Box::new(value));
    }

    /// Append `items` to the list summary `name` (created empty if new): what several tasks
    /// hand over under one name (their traces).
    ///
    /// A summary of that name of another type is replaced.
    pub fn extend<T: Any + Send>(&self, name: &str, items: Vec<T>) {
        let mut board = self.board();
        match board.get_mut(name).and_then(|v| v.downcast_mut::<Vec<T>>()) {
            Some(list) => list.extend(items),
            None => {
                board.insert(name.to_string(), Box::new(items));
            }
        }
    }

    /// Take summary `name` out, if one of type `T` was handed over.
    pub fn take<T: Any>(&self, name: &str) -> Option<T> {
        let mut board = self.board();
        if !board.get(name).is_some_and(|v| v.is::<T>()) {
            return None;
        }
        board
            .remove(name)
            .and_then(|v| v.downcast::<T>().ok())
            .map(|v| *v)
    }

    /// The names handed over and not taken yet.
    pub fn names(&self) -> Vec<String> {
        self.board().keys().cloned().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_summary_of_another_type_is_not_taken_and_stays() {
        let run = Summaries::default();
        run.put("monitor", 3_i32);
        assert_eq!(run.take::<u64>("monitor"), None);
        assert_eq!(run.names(), ["monitor"]);
        assert_eq!(run.take::<i32>("monitor"), Some(3));
        assert!(run.names().is_empty());
    }

    #[test]
    fn clones_share_one_board_across_threads() {
        let run = Summaries::default();
        let handles: Vec<_> = (0..4)
            .map(|k| {
                let r = run.clone();
                std::thread::spawn(move || r.extend("drift", vec![k]))
            })
            .collect();
        for h in handles {
            h.join().unwrap();
        }
        let mut all = run.take::<Vec<i32>>("drift").unwrap();
        all.sort();
        assert_eq!(all, [0, 1, 2, 3]);
    }
}
