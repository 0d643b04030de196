//! The Unitree remote controller: `wireless_remote[40]` in `LowState_`, or
//! `WirelessController_` on `rt/wirelesscontroller`.
//!
//! Layout of the 40 bytes: bytes 2–3 the key mask (little-endian u16), then little-endian
//! floats lx at 4, rx at 8, ry at 12, L2 at 16, ly at 20.

use crate::wire::WirelessController;

/// One key of the remote: its bit in the key mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum Key {
    /// R1.
    R1 = 1 << 0,
    /// L1.
    L1 = 1 << 1,
    /// Start.
    Start = 1 << 2,
    /// Select.
    Select = 1 << 3,
    /// R2.
    R2 = 1 << 4,
    /// L2.
    L2 = 1 << 5,
    /// F1.
    F1 = 1 << 6,
    /// F2.
    F2 = 1 << 7,
    /// A.
    A = 1 << 8,
    /// B.
    B = 1 << 9,
    /// X.
    X = 1 << 10,
    /// Y.
    Y = 1 << 11,
    /// D-pad up.
    Up = 1 << 12,
    /// D-pad right.
    Right = 1 << 13,
    /// D-pad down.
    Down = 1 << 14,
    /// D-pad left.
    Left = 1 << 15,
}

impl Key {
    /// Every key, in bit order.
    pub const ALL: [Key; 16] = [
        Key::R1,
        Key::L1,
        Key::Start,
        Key::Select,
        Key::R2,
        Key::L2,
        Key::F1,
        Key::F2,
        Key::A,
        Key::B,
        Key::X,
        Key::Y,
        Key::Up,
        Key::Right,
        Key::Down,
        Key::Left,
    ];

    /// The key's bit.
    pub fn bit(self) -> u16 {
        self as u16
    }

    /// Parse a key name (case-insensitive): `start`, `select`, `a`, `l2`, `up`, ...
    pub fn parse(name: &str) -> Option<Key> {
        let n = name.to_ascii_lowercase();
        Key::ALL
            .into_iter()
            .find(|k| format!("{k:?}").to_ascii_lowercase() == n)
    }
}

/// A decoded remote reading. Non-finite stick values read as 0.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Remote {
    /// Key mask ([`Key`] bits).
    pub keys: u16,
    /// Left stick x, −1 … 1 (right +).
    pub lx: f32,
    /// Left stick y (forward +).
    pub ly: f32,
    /// Right stick x (right +).
    pub rx: f32,
    /// Right stick y.
    pub ry: f32,
    /// L2 trigger.
    pub l2: f32,
}

fn f(b: &[u8; 40], at: usize) -> f32 {
    let v = f32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]);
    if v.is_finite() {
        v.clamp(-1.0, 1.0)
    } else {
        0.0
    }
}

impl Remote {
    /// Decode `wireless_remote[40]`.
    pub fn from_bytes(b: &[u8; 40]) -> Remote {
        Remote {
            keys: u16::from_le_bytes([b[2], b[3]]),
            lx: f(b, 4),
            rx: f(b, 8),
            ry: f(b, 12),
            l2: f(b, 16),
            ly: f(b, 20),
        }
    }

    /// Encode into `wireless_remote[40]` (what the emulator sends).
    pub fn to_bytes(&self) -> [u8; 40] {
        let mut b = [0u8; 40];
        b[2..4].copy_from_slice(&self.keys.to_le_bytes());
        b[4..8].copy_from_slice(&self.lx.to_le_bytes());
        b[8..12].copy_from_slice(&self.rx.to_le_bytes());
        b[12..16].copy_from_slice(&self.ry.to_le_bytes());
        b[16..20].copy_from_slice(&self.l2.to_le_bytes());
        b[20..24].copy_from_slice(&self.ly.to_le_bytes());
        b
    }

    /// From a `WirelessController_` message.
    pub fn from_controller(c: &WirelessController) -> Remote {
        let g = |v: f32| {
            if v.is_finite() {
                v.clamp(-1.0, 1.0)
            } else {
                0.0
            }
        };
        Remote {
            keys: c.keys,
            lx: g(c.lx),
            ly: g(c.ly),
            rx: g(c.rx),
            ry: g(c.ry),
            l2: 0.0,
        }
    }

    /// True while `key` is held.
    pub fn held(&self, key: Key) -> bool {
        self.keys & key.bit() != 0
    }

    /// The velocity command (vx, vy, yaw rate) of the sticks: (ly, −lx, −rx), each with a
    /// dead band (|v| below `dead_band` reads 0, the rest rescaled to reach 1 at full stick)
    /// and scaled by `scale`.
    pub fn velocity(&self, dead_band: f32, scale: [f32; 3]) -> [f32; 3] {
        let d = dead_band.clamp(0.0, 0.99);
        let band = |v: f32| {
            if v.abs() <= d {
                0.0
            } else {
                v.signum() * (v.abs() - d) / (1.0 - d)
            }
        };
        [
            band(self.ly) * scale[0],
            band(-self.lx) * scale[1],
            band(-self.rx) * scale[2],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_keys_and_sticks_at_the_sdk_offsets() {
        let mut b = [0u8; 40];
        b[2] = 0x04; // Start
        b[3] = 0x01; // A (bit 8)
        b[4..8].copy_from_slice(&0.5f32.to_le_bytes()); // lx
        b[8..12].copy_from_slice(&(-0.25f32).to_le_bytes()); // rx
        b[20..24].copy_from_slice(&1.0f32.to_le_bytes()); // ly
        let r = Remote::from_bytes(&b);
        assert!(r.held(Key::Start) && r.held(Key::A) && !r.held(Key::Select));
        assert_eq!((r.lx, r.rx, r.ly), (0.5, -0.25, 1.0));
        assert_eq!(Remote::from_bytes(&r.to_bytes()), r);
    }

    #[test]
    fn velocity_is_ly_minus_lx_minus_rx_with_dead_band() {
        let r = Remote {
            ly: 1.0,
            lx: 0.5,
            rx: -1.0,
            ..Default::default()
        };
        let v = r.velocity(0.1, [1.0, 1.0, 1.0]);
        assert!((v[0] - 1.0).abs() < 1e-6);
        assert!((v[1] + (0.4 / 0.9)).abs() < 1e-6, "{v:?}");
        assert!((v[2] - 1.0).abs() < 1e-6);
        let small = Remote {
            ly: 0.05,
            lx: -0.09,
            rx: 0.1,
            ..Default::default()
        };
        assert_eq!(small.velocity(0.1, [1.0; 3]), [0.0, 0.0, 0.0]);
    }

    #[test]
    fn garbage_floats_read_as_zero_and_names_parse() {
        let mut b = [0xFFu8; 40];
        b[2] = 0;
        b[3] = 0;
        let r = Remote::from_bytes(&b);
        assert_eq!((r.lx, r.ly, r.rx, r.ry), (0.0, 0.0, 0.0, 0.0));
        assert_eq!(Key::parse("Start"), Some(Key::Start));
        assert_eq!(Key::parse("select"), Some(Key::Select));
        assert_eq!(Key::parse("l2"), Some(Key::L2));
        assert_eq!(Key::parse("nope"), None);
    }
}
