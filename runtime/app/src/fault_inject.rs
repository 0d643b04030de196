//! Fault injection for the tests of "no silent task death", compiled into **debug builds
//! only** (the test profile): `DOGGY_RT_TEST_PANIC=<task>@<tick>` makes that task panic in
//! that tick (or the first one after it, if the executor skipped that release), inside the executor, exactly as a bug in its code would. A release build (what
//! is deployed) has no such hook — it is not a configuration key, and [`wrap`] returns the
//! task untouched there.

use doggy_sched::Task;

/// The environment variable read by debug builds.
pub const ENV: &str = "DOGGY_RT_TEST_PANIC";

/// `task@tick` → (task, tick).
pub fn parse(spec: &str) -> Option<(&str, u64)> {
    let (task, tick) = spec.split_once('@')?;
    Some((task, tick.parse().ok()?))
}

/// The task, made to panic at the tick [`ENV`] names for it (debug builds).
#[cfg(debug_assertions)]
pub fn wrap(name: &str, task: Box<dyn Task>) -> Box<dyn Task> {
    let spec = std::env::var(ENV).unwrap_or_default();
    match parse(&spec) {
        Some((t, at)) if t == name => Box::new(Panicking { inner: task, at }),
        _ => task,
    }
}

/// The task untouched (release builds have no fault injection).
#[cfg(not(debug_assertions))]
pub fn wrap(_name: &str, task: Box<dyn Task>) -> Box<dyn Task> {
    task
}

#[cfg(debug_assertions)]
struct Panicking {
    inner: Box<dyn Task>,
    at: u64,
}

#[cfg(debug_assertions)]
impl Task for Panicking {
    fn tick(&mut self, ctx: &doggy_sched::TickContext) -> Result<(), doggy_sched::TaskError> {
        if ctx.tick >= self.at {
            panic!("injected fault ({ENV}) at tick {}", ctx.tick);
        }
        self.inner.tick(ctx)
    }
    fn observe(&mut self, record: &doggy_sched::TickRecord) {
        self.inner.observe(record);
    }
    fn run_failing(&mut self) {
        self.inner.run_failing();
    }
    fn finish(&mut self) -> Result<(), doggy_sched::TaskError> {
        self.inner.finish()
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn specs_parse() {
        assert_eq!(super::parse("pd@1500"), Some(("pd", 1500)));
        assert_eq!(super::parse("pd"), None);
        assert_eq!(super::parse("pd@x"), None);
    }
}
