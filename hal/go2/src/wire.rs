//! unitree_sdk2's Go2 low-level messages as C in-memory images, and their CRC.
//!
//! Every struct here is `#[repr(C)]` with the padding the C compiler inserts written out as
//! private `_pad` fields, so that (a) the layout equals the C struct Cyclone's `idlc`
//! generates from `idl/unitree_go.idl` (checked against the compiled C in the tests), the
//! buffer handed to `dds_write`/`dds_take`; and (b) the struct is `bytemuck::Pod`, so every
//! byte pattern is a valid value and decoding garbage can never be undefined behaviour.
//!
//! The CRC is the SDK's: over the C image (natural alignment, padding included, padding
//! zero) as little-endian `u32` words, all words but the last (the `crc` field itself).
//! Polynomial 0x04C11DB7, init 0xFFFFFFFF, each word fed MSB first, no reflection, no final
//! xor: CRC-32/MPEG-2 over each word's bytes in big-endian order.

use bytemuck::{Pod, Zeroable};

#[cfg(target_endian = "big")]
compile_error!("the SDK's CRC is defined over little-endian C images");

/// First two bytes of every LowCmd/LowState.
pub const HEAD: [u8; 2] = [0xFE, 0xEF];
/// `level_flag` of low-level control.
pub const LEVEL_FLAG_LOW: u8 = 0xFF;
/// Motor mode: servo (the driver runs `tau + kp (q* − q) + kd (dq* − dq)`).
pub const MODE_SERVO: u8 = 0x01;
/// Motor mode: off.
pub const MODE_OFF: u8 = 0x00;
/// Position target meaning "no position target".
pub const POS_STOP_F: f32 = 2.146e9;
/// Velocity target meaning "no velocity target".
pub const VEL_STOP_F: f32 = 16000.0;
/// Motor slots in a message (the Go2 uses 0–11).
pub const NUM_MOTORS: usize = 20;

/// Size of the C image of [`LowCmd`], bytes.
pub const LOW_CMD_SIZE: usize = 812;
/// Size of the C image of [`LowState`], bytes.
pub const LOW_STATE_SIZE: usize = 1180;

/// `unitree_go::msg::dds_::MotorCmd_`.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct MotorCmd {
    /// 0x01 servo, 0x00 off.
    pub mode: u8,
    _pad: [u8; 3],
    /// Position target, rad ([`POS_STOP_F`]: none).
    pub q: f32,
    /// Velocity target, rad/s ([`VEL_STOP_F`]: none).
    pub dq: f32,
    /// Feed-forward torque, N·m.
    pub tau: f32,
    /// Position gain.
    pub kp: f32,
    /// Velocity gain.
    pub kd: f32,
    /// Reserved.
    pub reserve: [u32; 3],
}

/// `unitree_go::msg::dds_::BmsCmd_`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct BmsCmd {
    /// Battery off request.
    pub off: u8,
    /// Reserved.
    pub reserve: [u8; 3],
}

/// `unitree_go::msg::dds_::LowCmd_` (812 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct LowCmd {
    /// [`HEAD`].
    pub head: [u8; 2],
    /// [`LEVEL_FLAG_LOW`].
    pub level_flag: u8,
    /// Reserved.
    pub frame_reserve: u8,
    /// Serial number.
    pub sn: [u32; 2],
    /// Version.
    pub version: [u32; 2],
    /// Bandwidth.
    pub bandwidth: u16,
    _pad0: [u8; 2],
    /// Motors in SDK order (FR, FL, RR, RL × hip, thigh, calf; 12–19 unused).
    pub motor_cmd: [MotorCmd; NUM_MOTORS],
    /// Battery.
    pub bms_cmd: BmsCmd,
    /// Remote bytes (unused in commands).
    pub wireless_remote: [u8; 40],
    /// LEDs.
    pub led: [u8; 12],
    /// Fans.
    pub fan: [u8; 2],
    /// GPIO.
    pub gpio: u8,
    _pad1: u8,
    /// Reserved (doggy-rt puts its command sequence number here; the emulator echoes it in
    /// `LowState::reserve` to measure the round trip).
    pub reserve: u32,
    /// [`crc32_words`] over all previous words of the image.
    pub crc: u32,
}

/// `unitree_go::msg::dds_::IMUState_`.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct ImuState {
    /// Orientation (w, x, y, z).
    pub quaternion: [f32; 4],
    /// Angular velocity, body frame, rad/s.
    pub gyroscope: [f32; 3],
    /// Specific force, body frame, m/s².
    pub accelerometer: [f32; 3],
    /// Roll, pitch, yaw, rad.
    pub rpy: [f32; 3],
    /// Temperature, °C.
    pub temperature: u8,
    _pad: [u8; 3],
}

/// `unitree_go::msg::dds_::MotorState_`.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct MotorState {
    /// Mode.
    pub mode: u8,
    _pad0: [u8; 3],
    /// Position, rad.
    pub q: f32,
    /// Velocity, rad/s.
    pub dq: f32,
    /// Acceleration, rad/s².
    pub ddq: f32,
    /// Estimated torque, N·m.
    pub tau_est: f32,
    /// Raw position.
    pub q_raw: f32,
    /// Raw velocity.
    pub dq_raw: f32,
    /// Raw acceleration.
    pub ddq_raw: f32,
    /// Temperature, °C.
    pub temperature: u8,
    _pad1: [u8; 3],
    /// Lost-packet counter.
    pub lost: u32,
    /// Reserved.
    pub reserve: [u32; 2],
}

/// `unitree_go::msg::dds_::BmsState_`.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct BmsState {
    /// Version, high byte.
    pub version_high: u8,
    /// Version, low byte.
    pub version_low: u8,
    /// Status.
    pub status: u8,
    /// State of charge, %.
    pub soc: u8,
    /// Current, mA.
    pub current: i32,
    /// Cycle count.
    pub cycle: u16,
    /// NTC temperatures.
    pub bq_ntc: [u8; 2],
    /// MCU NTC temperatures.
    pub mcu_ntc: [u8; 2],
    /// Cell voltages, mV.
    pub cell_vol: [u16; 15],
}

/// `unitree_go::msg::dds_::LowState_` (1180 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct LowState {
    /// [`HEAD`].
    pub head: [u8; 2],
    /// Level flag.
    pub level_flag: u8,
    /// Reserved.
    pub frame_reserve: u8,
    /// Serial number.
    pub sn: [u32; 2],
    /// Version.
    pub version: [u32; 2],
    /// Bandwidth.
    pub bandwidth: u16,
    _pad0: [u8; 2],
    /// IMU.
    pub imu_state: ImuState,
    /// Motors in SDK order.
    pub motor_state: [MotorState; NUM_MOTORS],
    /// Battery.
    pub bms_state: BmsState,
    /// Foot force (FR, FL, RR, RL), raw units.
    pub foot_force: [i16; 4],
    /// Estimated foot force.
    pub foot_force_est: [i16; 4],
    /// Robot time, ms.
    pub tick: u32,
    /// Remote controller bytes; see [`crate::remote`].
    pub wireless_remote: [u8; 40],
    /// Bit flags.
    pub bit_flag: u8,
    _pad1: [u8; 3],
    /// ADC reel.
    pub adc_reel: f32,
    /// NTC 1 temperature.
    pub temperature_ntc1: u8,
    /// NTC 2 temperature.
    pub temperature_ntc2: u8,
    _pad2: [u8; 2],
    /// Battery voltage, V.
    pub power_v: f32,
    /// Battery current, A.
    pub power_a: f32,
    /// Fan speeds.
    pub fan_frequency: [u16; 4],
    /// Reserved (the emulator echoes `LowCmd::reserve` here).
    pub reserve: u32,
    /// [`crc32_words`] over all previous words of the image.
    pub crc: u32,
}

/// `unitree_go::msg::dds_::WirelessController_` (topic `rt/wirelesscontroller`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct WirelessController {
    /// Left stick x (right +).
    pub lx: f32,
    /// Left stick y (forward +).
    pub ly: f32,
    /// Right stick x.
    pub rx: f32,
    /// Right stick y.
    pub ry: f32,
    /// Key mask, see [`crate::remote::Key`].
    pub keys: u16,
    _pad: [u8; 2],
}

const _: () = assert!(std::mem::size_of::<MotorCmd>() == 36);
const _: () = assert!(std::mem::size_of::<LowCmd>() == LOW_CMD_SIZE);
const _: () = assert!(std::mem::size_of::<MotorState>() == 48);
const _: () = assert!(std::mem::size_of::<ImuState>() == 56);
const _: () = assert!(std::mem::size_of::<BmsState>() == 44);
const _: () = assert!(std::mem::size_of::<LowState>() == LOW_STATE_SIZE);
const _: () = assert!(std::mem::size_of::<WirelessController>() == 20);

/// A message that could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// Wrong number of bytes for the C image.
    #[error("{what}: {got} bytes, expected {expected}")]
    Length {
        /// Message type.
        what: &'static str,
        /// Bytes given.
        got: usize,
        /// Bytes expected.
        expected: usize,
    },
    /// The CRC field does not match the content.
    #[error("{what}: bad CRC (field {field:#010x}, computed {computed:#010x})")]
    Crc {
        /// Message type.
        what: &'static str,
        /// The message's `crc`.
        field: u32,
        /// CRC of its content.
        computed: u32,
    },
}

const POLY: u32 = 0x04C1_1DB7;

const fn make_table() -> [u32; 256] {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = (i as u32) << 24;
        let mut k = 0;
        while k < 8 {
            c = if c & 0x8000_0000 != 0 {
                (c << 1) ^ POLY
            } else {
                c << 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

static TABLE: [u32; 256] = make_table();

/// CRC-32/MPEG-2 of a byte string (MSB first, init 0xFFFFFFFF, no final xor).
pub fn crc32_mpeg2(bytes: &[u8]) -> u32 {
    bytes.iter().fold(0xFFFF_FFFF, |crc, &b| {
        (crc << 8) ^ TABLE[((crc >> 24) ^ u32::from(b)) as usize]
    })
}

/// The SDK's CRC over words: each word fed MSB first (= [`crc32_mpeg2`] over the words'
/// big-endian bytes).
pub fn crc32_words(words: &[u32]) -> u32 {
    words.iter().fold(0xFFFF_FFFF, |mut crc, &w| {
        for b in w.to_be_bytes() {
            crc = (crc << 8) ^ TABLE[((crc >> 24) ^ u32::from(b)) as usize];
        }
        crc
    })
}

/// The SDK's CRC of a C image whose last word is the CRC field.
fn image_crc(image: &[u8]) -> u32 {
    let body = &image[..image.len() - 4];
    body.chunks_exact(4).fold(0xFFFF_FFFF, |mut crc, w| {
        // Little-endian word, fed MSB first: its bytes in reverse order.
        for &b in [w[3], w[2], w[1], w[0]].iter() {
            crc = (crc << 8) ^ TABLE[((crc >> 24) ^ u32::from(b)) as usize];
        }
        crc
    })
}

macro_rules! image_methods {
    ($ty:ty, $name:literal, $size:expr) => {
        impl $ty {
            /// The C in-memory image (padding as stored: zero unless someone wrote it).
            pub fn as_bytes(&self) -> &[u8] {
                bytemuck::bytes_of(self)
            }

            /// The SDK CRC of this message's content (padding counted as zero).
            pub fn compute_crc(&self) -> u32 {
                let mut copy = *self;
                copy.clear_padding();
                image_crc(bytemuck::bytes_of(&copy))
            }

            /// Zero the padding and set `crc`. Call after the last field change.
            pub fn seal(&mut self) {
                self.clear_padding();
                self.crc = self.compute_crc();
            }

            /// True when `crc` matches the content.
            pub fn crc_ok(&self) -> bool {
                self.crc == self.compute_crc()
            }

            /// Check the CRC of a message received as a struct (e.g. from DDS).
            pub fn verify(&self) -> Result<(), WireError> {
                let computed = self.compute_crc();
                if computed == self.crc {
                    Ok(())
                } else {
                    Err(WireError::Crc {
                        what: $name,
                        field: self.crc,
                        computed,
                    })
                }
            }

            /// Decode a C image: exactly the right length and a matching CRC, else an error.
            /// Never panics, whatever the bytes.
            pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
                if bytes.len() != $size {
                    return Err(WireError::Length {
                        what: $name,
                        got: bytes.len(),
                        expected: $size,
                    });
                }
                let msg: Self = bytemuck::pod_read_unaligned(bytes);
                msg.verify()?;
                Ok(msg)
            }
        }
    };
}

image_methods!(LowCmd, "LowCmd_", LOW_CMD_SIZE);
image_methods!(LowState, "LowState_", LOW_STATE_SIZE);

impl MotorCmd {
    /// A stopped motor: servo mode, no position or velocity target, zero gains and torque.
    pub fn stopped() -> Self {
        Self {
            mode: MODE_SERVO,
            q: POS_STOP_F,
            dq: VEL_STOP_F,
            ..Self::zeroed()
        }
    }
}

impl Default for MotorCmd {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl LowCmd {
    /// A command as the SDK initialises one: head, low-level flag, every motor stopped.
    pub fn new() -> Self {
        let mut c = Self::zeroed();
        c.head = HEAD;
        c.level_flag = LEVEL_FLAG_LOW;
        c.motor_cmd = [MotorCmd::stopped(); NUM_MOTORS];
        c
    }

    fn clear_padding(&mut self) {
        self._pad0 = [0; 2];
        self._pad1 = 0;
        for m in &mut self.motor_cmd {
            m._pad = [0; 3];
        }
    }
}

impl Default for LowCmd {
    fn default() -> Self {
        Self::new()
    }
}

impl LowState {
    /// An all-zero state with the SDK head and level flag.
    pub fn new() -> Self {
        let mut s = Self::zeroed();
        s.head = HEAD;
        s.level_flag = LEVEL_FLAG_LOW;
        s
    }

    fn clear_padding(&mut self) {
        self._pad0 = [0; 2];
        self._pad1 = [0; 3];
        self._pad2 = [0; 2];
        self.imu_state._pad = [0; 3];
        for m in &mut self.motor_state {
            m._pad0 = [0; 3];
            m._pad1 = [0; 3];
        }
    }
}

impl Default for LowState {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The SDK's own loop, bit by bit, as an independent reference.
    fn sdk_crc32_core(words: &[u32]) -> u32 {
        let mut crc: u32 = 0xFFFF_FFFF;
        for &data in words {
            let mut xbit: u32 = 1 << 31;
            for _ in 0..32 {
                if crc & 0x8000_0000 != 0 {
                    crc = (crc << 1) ^ POLY;
                } else {
                    crc <<= 1;
                }
                if data & xbit != 0 {
                    crc ^= POLY;
                }
                xbit >>= 1;
            }
        }
        crc
    }

    #[test]
    fn check_value_of_crc32_mpeg2() {
        assert_eq!(crc32_mpeg2(b"123456789"), 0x0376_E6E7);
    }

    #[test]
    fn word_crc_equals_the_sdk_loop_and_mpeg2_over_big_endian_bytes() {
        let words = [0x3132_3334u32, 0xDEAD_BEEF, 0, 0xFFFF_FFFF, 7];
        let be: Vec<u8> = words.iter().flat_map(|w| w.to_be_bytes()).collect();
        assert_eq!(crc32_words(&words), sdk_crc32_core(&words));
        assert_eq!(crc32_words(&words), crc32_mpeg2(&be));
        // "1234" "5678" as big-endian words, then the check string's 9th byte is not a word:
        // the first 8 bytes agree with the byte-wise CRC.
        assert_eq!(
            crc32_words(&[0x3132_3334, 0x3536_3738]),
            crc32_mpeg2(b"12345678")
        );
    }

    fn words_of(bytes: &[u8]) -> Vec<u32> {
        bytes
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    }

    /// A LowCmd built by hand, byte by byte at the C offsets, without the struct.
    #[test]
    fn hand_built_low_cmd_image_matches_the_struct_and_its_crc() {
        let mut img = vec![0u8; LOW_CMD_SIZE];
        img[0] = 0xFE;
        img[1] = 0xEF;
        img[2] = 0xFF;
        for i in 0..NUM_MOTORS {
            let o = 24 + 36 * i;
            img[o] = 0x01;
            let (q, dq, kp, kd): (f32, f32, f32, f32) = if i < 12 {
                (0.1 * i as f32, 0.0, 20.0, 0.5)
            } else {
                (POS_STOP_F, VEL_STOP_F, 0.0, 0.0)
            };
            img[o + 4..o + 8].copy_from_slice(&q.to_le_bytes());
            img[o + 8..o + 12].copy_from_slice(&dq.to_le_bytes());
            img[o + 16..o + 20].copy_from_slice(&kp.to_le_bytes());
            img[o + 20..o + 24].copy_from_slice(&kd.to_le_bytes());
        }
        let crc = sdk_crc32_core(&words_of(&img)[..202]);
        img[808..812].copy_from_slice(&crc.to_le_bytes());

        let mut cmd = LowCmd::new();
        for i in 0..12 {
            let m = &mut cmd.motor_cmd[i];
            m.q = 0.1 * i as f32;
            m.dq = 0.0;
            m.kp = 20.0;
            m.kd = 0.5;
        }
        cmd.seal();
        assert_eq!(cmd.crc, crc);
        assert_eq!(cmd.as_bytes(), &img[..]);
        let decoded = LowCmd::decode(&img).unwrap();
        assert_eq!(decoded, cmd);
    }

    #[test]
    fn a_flipped_byte_is_rejected_anywhere_in_the_content() {
        let mut cmd = LowCmd::new();
        cmd.motor_cmd[4].kp = 35.0;
        cmd.seal();
        let good = cmd.as_bytes().to_vec();
        // Padding bytes are not content (the CRC treats them as zero), every other byte is.
        let pad = [22usize, 23, 803];
        for i in 0..LOW_CMD_SIZE {
            let motor_pad = (24..744).contains(&i) && (1..4).contains(&((i - 24) % 36));
            if pad.contains(&i) || motor_pad {
                continue;
            }
            let mut bad = good.clone();
            bad[i] ^= 0x10;
            assert!(
                matches!(LowCmd::decode(&bad), Err(WireError::Crc { .. })),
                "flip at byte {i} not caught"
            );
        }
    }

    #[test]
    fn low_state_round_trip_and_garbage() {
        let mut s = LowState::new();
        s.tick = 1234;
        s.motor_state[3].q = 0.7;
        s.imu_state.quaternion = [1.0, 0.0, 0.0, 0.0];
        s.wireless_remote[2] = 0x04;
        s.seal();
        let img = s.as_bytes().to_vec();
        assert_eq!(LowState::decode(&img).unwrap(), s);
        assert!(matches!(
            LowState::decode(&img[..100]),
            Err(WireError::Length { got: 100, .. })
        ));
        assert!(LowState::decode(&[]).is_err());
        assert!(LowCmd::decode(&img).is_err(), "a LowState is not a LowCmd");
        // Deterministic garbage of every length near the real one: errors, never panics.
        let mut x: u32 = 0x1234_5678;
        for len in [0usize, 1, 811, 812, 813, 1179, 1180, 1181, 4096] {
            let bytes: Vec<u8> = (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 17;
                    x ^= x << 5;
                    x as u8
                })
                .collect();
            assert!(LowState::decode(&bytes).is_err());
            assert!(LowCmd::decode(&bytes).is_err());
        }
    }

    #[test]
    fn padding_does_not_change_the_crc() {
        let mut s = LowState::new();
        s.motor_state[0].q = 1.0;
        s.seal();
        let mut img = s.as_bytes().to_vec();
        img[22] = 0xAA; // pad after bandwidth
        let dirty: LowState = bytemuck::pod_read_unaligned(&img);
        assert!(dirty.crc_ok());
    }

    #[test]
    fn stopped_motors_carry_the_sdk_constants() {
        let c = LowCmd::new();
        assert_eq!(c.head, [0xFE, 0xEF]);
        assert_eq!(c.level_flag, 0xFF);
        for m in &c.motor_cmd {
            assert_eq!(
                (m.mode, m.q, m.dq, m.kp, m.kd, m.tau),
                (1, 2.146e9, 16000.0, 0.0, 0.0, 0.0)
            );
        }
    }
}
