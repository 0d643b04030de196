//! The mapping behind `doggy-rt teleop`: keys and gamepad events → [`OperatorCommand`].
//! Pure state, no terminal and no device: the binary feeds it what it reads.
//!
//! Gamepad (Linux joystick API, `/dev/input/js*`), laid out like the Go2 remote: left stick
//! forward/back and sideways, right stick yaw (velocity `(ly, −lx, −rx)` scaled to the
//! limits below); A walk, X catch, B stand, Back/Select stop (damping).
//!
//! ```
//! use doggy_operator::teleop::{Key, Teleop};
//! let mut t = Teleop::default();
//! t.key(Key::Char('k')); // walk
//! t.key(Key::Char('w'));
//! t.key(Key::Char('w'));
//! assert!((t.command().vx - 0.2).abs() < 1e-6);
//! t.key(Key::Char(' ')); // zero velocity
//! assert_eq!(t.command().vx, 0.0);
//! ```

use doggy_contract::CommandMode;

use crate::{OperatorCommand, LIMITS};

/// What the keyboard and the gamepad do, for the screen.
pub const HELP: &str = "keys: k walk · c catch · t stand · x STOP (damping, latched until `doggy-rt reset`) · w/s forward ±0.1 m/s · \
a/d left/right ±0.1 m/s · q/e turn ±0.2 rad/s · space zero velocity · Esc or Ctrl-C quit (sends stand)\n\
gamepad: left stick move, right stick turn · A walk · X catch · B stand · Back/Select STOP";

/// A key press.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// A character key.
    Char(char),
    /// Escape.
    Esc,
}

/// What the caller should do after an input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    /// Nothing changed.
    None,
    /// The command changed: publish it.
    Publish,
    /// The operator wants to leave (send a stand command first).
    Quit,
}

/// Speed steps per key press.
const STEP_V: f32 = 0.1;
const STEP_YAW: f32 = 0.2;
/// Full stick deflection, as a share of [`LIMITS`] (a gamepad is for walking, not racing).
const STICK_SHARE: f32 = 0.5;
/// Stick values below this share of full deflection are 0 (a pad at rest is not exactly 0).
const DEADZONE: f32 = 0.08;

/// Teleop state: the current command and the gamepad's stick positions.
#[derive(Debug, Clone)]
pub struct Teleop {
    cmd: OperatorCommand,
    /// Left x, left y, right x in [−1, 1].
    sticks: [f32; 3],
}

impl Default for Teleop {
    fn default() -> Self {
        Self {
            cmd: OperatorCommand::stand(),
            sticks: [0.0; 3],
        }
    }
}

fn clamp_step(v: f32, d: f32, limit: f32) -> f32 {
    // Round to the step so repeated presses land on clean values.
    let x = ((v + d) / d.abs()).round() * d.abs();
    x.clamp(-limit, limit)
}

impl Teleop {
    /// The command to publish now.
    pub fn command(&self) -> OperatorCommand {
        self.cmd
    }

    /// A key press.
    pub fn key(&mut self, k: Key) -> Effect {
        let c = &mut self.cmd;
        match k {
            Key::Esc => return Effect::Quit,
            Key::Char(ch) => match ch.to_ascii_lowercase() {
                'k' => c.mode = CommandMode::Walk,
                'c' => c.mode = CommandMode::Catch,
                't' => c.mode = CommandMode::Stand,
                'x' => {
                    *c = OperatorCommand::stand();
                    c.mode = CommandMode::Stop;
                }
                'w' => c.vx = clamp_step(c.vx, STEP_V, LIMITS.0),
                's' => c.vx = clamp_step(c.vx, -STEP_V, LIMITS.0),
                'a' => c.vy = clamp_step(c.vy, STEP_V, LIMITS.1),
                'd' => c.vy = clamp_step(c.vy, -STEP_V, LIMITS.1),
                'q' => c.yaw_rate = clamp_step(c.yaw_rate, STEP_YAW, LIMITS.2),
                'e' => c.yaw_rate = clamp_step(c.yaw_rate, -STEP_YAW, LIMITS.2),
                ' ' => {
                    c.vx = 0.0;
                    c.vy = 0.0;
                    c.yaw_rate = 0.0;
                }
                _ => return Effect::None,
            },
        }
        Effect::Publish
    }

    /// A Linux joystick event (8 bytes: time u32, value i16, type u8, number u8).
    pub fn joystick_event(&mut self, ev: &[u8; 8]) -> Effect {
        let value = i16::from_le_bytes([ev[4], ev[5]]);
        let kind = ev[6] & !0x80; // the init flag marks the device's initial state
        let number = ev[7];
        match kind {
            1 if value != 0 => {
                let c = &mut self.cmd;
                match number {
                    0 => c.mode = CommandMode::Walk,
                    1 => c.mode = CommandMode::Stand,
                    2 => c.mode = CommandMode::Catch,
                    6 => {
                        *c = OperatorCommand::stand();
                        c.mode = CommandMode::Stop;
                    }
                    _ => return Effect::None,
                }
                Effect::Publish
            }
            2 => {
                let slot = match number {
                    0 => 0, // left x
                    1 => 1, // left y
                    3 => 2, // right x (xpad layout: 2 is the left trigger)
                    _ => return Effect::None,
                };
                let mut v = f32::from(value) / 32767.0;
                if v.abs() < DEADZONE {
                    v = 0.0;
                }
                self.sticks[slot] = v.clamp(-1.0, 1.0);
                let [lx, ly, rx] = self.sticks;
                // Stick y is positive down; the Go2 remote's mapping is (ly, −lx, −rx).
                self.cmd.vx = -ly * LIMITS.0 * STICK_SHARE;
                self.cmd.vy = -lx * LIMITS.1 * STICK_SHARE;
                self.cmd.yaw_rate = -rx * LIMITS.2 * STICK_SHARE;
                Effect::Publish
            }
            _ => Effect::None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn js(kind: u8, number: u8, value: i16) -> [u8; 8] {
        let v = value.to_le_bytes();
        [0, 0, 0, 0, v[0], v[1], kind, number]
    }

    #[test]
    fn keys_step_and_clamp_the_velocity() {
        let mut t = Teleop::default();
        assert_eq!(t.key(Key::Char('k')), Effect::Publish);
        for _ in 0..40 {
            t.key(Key::Char('w'));
        }
        assert_eq!(t.command().vx, LIMITS.0, "clamped at the limit");
        t.key(Key::Char('d'));
        assert!((t.command().vy + 0.1).abs() < 1e-6);
        t.key(Key::Char('q'));
        assert!((t.command().yaw_rate - 0.2).abs() < 1e-6);
        t.key(Key::Char('x'));
        assert_eq!(t.command().mode, CommandMode::Stop);
        assert_eq!(t.command().vx, 0.0, "stop zeroes the velocity");
        assert_eq!(t.key(Key::Char('z')), Effect::None);
        assert_eq!(t.key(Key::Esc), Effect::Quit);
    }

    #[test]
    fn gamepad_sticks_map_like_the_go2_remote() {
        let mut t = Teleop::default();
        t.joystick_event(&js(1, 0, 1)); // A: walk
        assert_eq!(t.command().mode, CommandMode::Walk);
        t.joystick_event(&js(2, 1, -32767)); // left stick full forward (y negative = up)
        t.joystick_event(&js(2, 0, 16384)); // half right
        t.joystick_event(&js(2, 3, -32767)); // right stick full left
        let c = t.command();
        assert!((c.vx - LIMITS.0 * STICK_SHARE).abs() < 1e-3, "{c:?}");
        assert!((c.vy + 0.5 * LIMITS.1 * STICK_SHARE).abs() < 1e-2, "{c:?}");
        assert!((c.yaw_rate - LIMITS.2 * STICK_SHARE).abs() < 1e-3, "{c:?}");
        t.joystick_event(&js(2, 1, 500)); // within the dead zone
        assert_eq!(t.command().vx, 0.0);
        t.joystick_event(&js(1 | 0x80, 6, 1)); // Back (even as an init event): stop
        assert_eq!(t.command().mode, CommandMode::Stop);
        assert_eq!(
            t.joystick_event(&js(1, 0, 0)),
            Effect::None,
            "release is ignored"
        );
    }
}
