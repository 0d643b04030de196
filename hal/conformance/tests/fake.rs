//! The conformance suite against the fake robot the service tests use.

use doggy_hal::fake::FakeRobot;
use doggy_hal_conformance::{FakeRig, Rig};

fn rig() -> Box<dyn Rig> {
    Box::new(FakeRig::new(FakeRobot::new()))
}

doggy_hal_conformance::conformance_tests!(rig());
