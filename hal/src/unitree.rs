//! Unitree's low-level wire facts for the G1 (`unitree_hg` IDL): `LowCmd_` and `LowState_`
//! with every field ([`LowCmdMsg`], [`LowStateMsg`]), their C memory images (1004 / 2092
//! bytes, zero padding) and CRC32 over them, and their XCDR1 little-endian DDS encoding (the
//! 4-byte encapsulation header and 1000 / 2088-byte payloads); decoding checks the CRC against
//! the C image of the decoded fields, never the wire bytes.
//!
//! CRC: polynomial 0x04C11DB7, initial 0xFFFF_FFFF, no reflection, no final XOR, fed one
//! little-endian `u32` word at a time, MSB first, over every word but the trailing `crc` field.
//! This is the C layout, not the CDR encoding (CDR does not pad `MotorCmd_` to 4 bytes).

use crate::{LowCommand, Mode};

/// Size of `LowCmd_` in C layout.
pub const LOW_CMD_SIZE: usize = 1004;
/// Size of `LowState_` in C layout.
pub const LOW_STATE_SIZE: usize = 2092;
/// Motor slots in the messages (29 used on the 29-DoF G1).
pub const MOTOR_SLOTS: usize = 35;
/// `mode_machine` of the G1 29-DoF rev_1_0 (the model tracc simulates).
pub const MODE_MACHINE_G1_29DOF_REV_1_0: u8 = 5;

/// Unitree CRC32 over `bytes` (length a multiple of 4), word by word.
pub fn crc32(bytes: &[u8]) -> u32 {
    const POLY: u32 = 0x04C1_1DB7;
    let mut crc: u32 = 0xFFFF_FFFF;
    for w in bytes.chunks_exact(4) {
        let data = u32::from_le_bytes([w[0], w[1], w[2], w[3]]);
        let mut bit: u32 = 1 << 31;
        while bit != 0 {
            let top = crc & 0x8000_0000 != 0;
            crc <<= 1;
            if top {
                crc ^= POLY;
            }
            if data & bit != 0 {
                crc ^= POLY;
            }
            bit >>= 1;
        }
    }
    crc
}

/// Write the CRC of a message whose last 4 bytes are its `crc` field.
pub fn seal(msg: &mut [u8]) {
    let n = msg.len() - 4;
    let crc = crc32(&msg[..n]);
    msg[n..].copy_from_slice(&crc.to_le_bytes());
}

/// Whether a message's trailing `crc` field matches its contents.
pub fn verify(msg: &[u8]) -> bool {
    if msg.len() < 4 || !msg.len().is_multiple_of(4) {
        return false;
    }
    let n = msg.len() - 4;
    crc32(&msg[..n]).to_le_bytes() == msg[n..]
}

/// Encode a command as the C image of Unitree's `LowCmd_` (serial pitch/roll mode, `mode_pr` =
/// 0), sealed ([`LowCmdMsg::from_command`]).
pub fn encode_low_cmd(cmd: &LowCommand, mode_machine: u8, out: &mut [u8; LOW_CMD_SIZE]) {
    LowCmdMsg::from_command(cmd, mode_machine).to_c_image(out);
}

/// The transport-independent half of a DDS link to the robot: decodes every received
/// `LowState_` (a bad CRC, length or encapsulation is counted and dropped, so it never reaches
/// the controller), remembers the robot's `mode_machine` from the latest valid state and
/// writes it into every command, and produces no command before the first valid state (the
/// robot ignores commands with a wrong `mode_machine`; units report different values).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotLink {
    mode_machine: Option<u8>,
    dropped: u64,
    received: u64,
    last: Option<LowStateMsg>,
}

impl RobotLink {
    /// A link that has seen no state yet.
    pub fn new() -> RobotLink {
        RobotLink::default()
    }

    /// Take one serialized `LowState_`: its measured state on success (the base estimate is
    /// marked invalid: the robot measures neither pelvis position nor linear velocity), else
    /// the reason it was dropped.
    pub fn on_state(
        &mut self,
        bytes: &[u8],
        stamp_ns: u64,
        out: &mut crate::LowState,
    ) -> Result<(), CodecError> {
        let m = match LowStateMsg::decode_cdr(bytes) {
            Ok(m) => m,
            Err(e) => {
                self.dropped += 1;
                return Err(e);
            }
        };
        self.received += 1;
        self.mode_machine = Some(m.mode_machine);
        for (o, s) in out.motors.iter_mut().zip(&m.motor_state) {
            o.q_rad = s.q;
            o.dq_rad_s = s.dq;
            o.tau_est_nm = s.tau_est;
            o.temp_casing_c = s.temperature[0];
            o.temp_winding_c = s.temperature[1];
            o.error_code = s.motorstate;
        }
        out.robot = crate::RobotStatus {
            robot_tick: m.tick,
            remote_buttons: remote_buttons(&m.wireless_remote),
            mode_machine: m.mode_machine,
            reported: 1,
        };
        out.imu.quat_wxyz = m.imu_state.quaternion;
        out.imu.gyro_rad_s = m.imu_state.gyroscope;
        out.imu.acc_m_s2 = m.imu_state.accelerometer;
        out.base = crate::BaseEstimate::default();
        out.tick = u64::from(m.tick);
        out.stamp_ns = stamp_ns;
        self.last = Some(m);
        Ok(())
    }

    /// The serialized `LowCmd_` of `cmd` with the latest state's `mode_machine`, or `None`
    /// before the first valid state.
    pub fn command(&self, cmd: &LowCommand, out: &mut [u8; 4 + LOW_CMD_PAYLOAD]) -> Option<()> {
        let mm = self.mode_machine?;
        LowCmdMsg::from_command(cmd, mm).encode_cdr(out);
        Some(())
    }

    /// States dropped (bad CRC, length or encapsulation).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Valid states received.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// The latest valid state with every field (remote, temperatures, error codes).
    pub fn last(&self) -> Option<&LowStateMsg> {
        self.last.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::MotorCommand;

    #[test]
    fn golden_crcs_from_the_sdk() {
        let mut cmd = [0u8; LOW_CMD_SIZE];
        assert_eq!(crc32(&cmd[..LOW_CMD_SIZE - 4]), 0xFE17_2F9F);
        let state = [0u8; LOW_STATE_SIZE];
        assert_eq!(crc32(&state[..LOW_STATE_SIZE - 4]), 0xD64B_B04A);
        // mode_machine 5, motors 0…28 enabled with q = 0.1·i, kp 40, kd 1.
        let low = LowCommand {
            tick: 0,
            mode: Mode::Enabled,
            motors: core::array::from_fn(|i| MotorCommand {
                q_target_rad: (0.1f64 * i as f64) as f32,
                kp: 40.0,
                kd: 1.0,
                ..Default::default()
            }),
        };
        encode_low_cmd(&low, 5, &mut cmd);
        assert_eq!(
            u32::from_le_bytes([cmd[1000], cmd[1001], cmd[1002], cmd[1003]]),
            0x2D82_BC79
        );
        assert!(verify(&cmd));
        cmd[500] ^= 1;
        assert!(!verify(&cmd));
    }

    /// The fact sheet's non-zero `LowState_` vector.
    fn sample_state() -> LowStateMsg {
        let mut s = LowStateMsg {
            version: [1, 2],
            mode_pr: 0,
            mode_machine: 5,
            tick: 123_456,
            ..LowStateMsg::default()
        };
        s.imu_state.quaternion = [1.0, 0.0, 0.0, 0.0];
        s.imu_state.accelerometer[2] = 9.81;
        s.imu_state.temperature = 40;
        for (i, m) in s.motor_state.iter_mut().take(29).enumerate() {
            m.q = (0.01f64 * i as f64) as f32;
            m.dq = (-0.02f64 * i as f64) as f32;
            m.tau_est = 0.5;
            m.temperature = [30, 35];
            m.vol = 48.0;
        }
        s.wireless_remote[2] = 0x04;
        s
    }

    #[test]
    fn message_goldens_all_zero_and_the_non_zero_state() {
        assert_eq!(LowCmdMsg::default().compute_crc(), 0xFE17_2F9F);
        assert_eq!(LowStateMsg::default().compute_crc(), 0xD64B_B04A);
        assert_eq!(sample_state().compute_crc(), 0x6E95_F2C7);
        assert_eq!(
            remote_buttons(&sample_state().wireless_remote),
            button::START
        );
        // The struct path and the C-image path agree on the command vector.
        let low = LowCommand {
            tick: 0,
            mode: Mode::Enabled,
            motors: core::array::from_fn(|i| MotorCommand {
                q_target_rad: (0.1f64 * i as f64) as f32,
                kp: 40.0,
                kd: 1.0,
                ..Default::default()
            }),
        };
        assert_eq!(LowCmdMsg::from_command(&low, 5).crc, 0x2D82_BC79);
    }

    /// A message whose every field holds a distinct marker (its own C offset), so a field in
    /// the wrong place shows.
    fn marked_state() -> LowStateMsg {
        let mut s = LowStateMsg {
            version: [0xA0, 0xA4],
            mode_pr: 0x08,
            mode_machine: 0x09,
            tick: 0x0C,
            ..LowStateMsg::default()
        };
        s.imu_state.quaternion = [16.0, 20.0, 24.0, 28.0];
        s.imu_state.temperature = 68;
        for (i, m) in s.motor_state.iter_mut().enumerate() {
            let base = (72 + 56 * i) as f32;
            m.mode = (i + 1) as u8;
            m.q = base + 4.0;
            m.motorstate = 0x1000 + i as u32;
            m.temperature = [i as i16, -(i as i16)];
        }
        s.wireless_remote = core::array::from_fn(|k| 0x80 | k as u8);
        s.reserve = [1, 2, 3, 4];
        s.seal();
        s
    }

    fn u32_at(b: &[u8], at: usize) -> u32 {
        u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
    }

    fn f32_at(b: &[u8], at: usize) -> f32 {
        f32::from_bits(u32_at(b, at))
    }

    #[test]
    fn wire_and_c_offsets_field_by_field() {
        let s = marked_state();
        let mut img = [0u8; LOW_STATE_SIZE];
        s.to_c_image(&mut img);
        let mut wire = [0u8; 4 + LOW_STATE_PAYLOAD];
        s.encode_cdr(&mut wire);
        assert_eq!(wire[..4], CDR_LE_HEADER);
        let p = &wire[4..];
        // C image (the fact sheet): tick @12, imu @16, motor i @72 + 56·i (q @+4, motorstate
        // @+36, temperature @+20), wireless_remote @2032, reserve @2072, crc @2088.
        assert_eq!((img[8], img[9], u32_at(&img, 12)), (0x08, 0x09, 0x0C));
        assert_eq!(f32_at(&img, 16), 16.0);
        for i in 0..MOTOR_SLOTS {
            let at = 72 + 56 * i;
            assert_eq!(img[at], (i + 1) as u8);
            assert_eq!(f32_at(&img, at + 4), at as f32 + 4.0);
            assert_eq!(i16::from_le_bytes([img[at + 20], img[at + 21]]), i as i16);
            assert_eq!(u32_at(&img, at + 36), 0x1000 + i as u32);
        }
        assert_eq!(img[2032], 0x80);
        assert_eq!(u32_at(&img, 2072), 1);
        assert_eq!(u32_at(&img, 2088), s.crc);
        // XCDR1 payload (the fact sheet): motor 0's mode @70, motor i's q @72 + 56·i,
        // wireless_remote @2028, crc @2084; no padding before a u8.
        assert_eq!(p[70], 1);
        for i in 0..MOTOR_SLOTS {
            assert_eq!(
                f32_at(p, 72 + 56 * i),
                (72 + 56 * i) as f32 + 4.0,
                "motor {i}"
            );
        }
        assert_eq!(p[2028], 0x80);
        assert_eq!(p[2028 + 39], 0x80 | 39);
        assert_eq!(u32_at(p, 2084), s.crc);
        assert_eq!(LowStateMsg::from_c_image(&img), s);

        // LowCmd_: C motor i @4 + 28·i, reserve @984, crc @1000; payload motor 0's mode @2,
        // motor i's q @4 + 28·i, reserve @980, crc @996.
        let mut c = LowCmdMsg {
            mode_pr: 1,
            mode_machine: 6,
            reserve: [7, 8, 9, 10],
            ..LowCmdMsg::default()
        };
        for (i, m) in c.motor_cmd.iter_mut().enumerate() {
            m.mode = 1 + i as u8;
            m.q = i as f32 + 0.5;
            m.kd = 8.0;
        }
        c.seal();
        let mut img = [0u8; LOW_CMD_SIZE];
        c.to_c_image(&mut img);
        let mut wire = [0u8; 4 + LOW_CMD_PAYLOAD];
        c.encode_cdr(&mut wire);
        let p = &wire[4..];
        assert_eq!((img[0], img[1], p[0], p[1]), (1, 6, 1, 6));
        assert_eq!(p[2], 1);
        for i in 0..MOTOR_SLOTS {
            assert_eq!(img[4 + 28 * i], 1 + i as u8);
            assert_eq!(f32_at(&img, 4 + 28 * i + 4), i as f32 + 0.5);
            assert_eq!(f32_at(p, 4 + 28 * i), i as f32 + 0.5, "motor {i}");
            assert_eq!(f32_at(p, 4 + 28 * i + 16), 8.0);
        }
        assert_eq!((u32_at(&img, 984), u32_at(p, 980)), (7, 7));
        assert_eq!((u32_at(&img, 1000), u32_at(p, 996)), (c.crc, c.crc));
        assert_eq!(LowCmdMsg::decode_cdr(&wire), Ok(c));
    }

    #[test]
    fn bad_length_header_or_crc_is_a_named_error() {
        let s = sample_state();
        let mut sealed = s;
        sealed.seal();
        let mut wire = [0u8; 4 + LOW_STATE_PAYLOAD];
        sealed.encode_cdr(&mut wire);
        assert_eq!(LowStateMsg::decode_cdr(&wire), Ok(sealed));
        let mut bad = wire;
        bad[4 + 100] ^= 0x10;
        assert!(matches!(
            LowStateMsg::decode_cdr(&bad),
            Err(CodecError::Crc {
                message: "LowState_",
                ..
            })
        ));
        let mut be = wire;
        be[1] = 0x00; // CDR_BE
        assert!(matches!(
            LowStateMsg::decode_cdr(&be),
            Err(CodecError::Encapsulation { .. })
        ));
        assert!(matches!(
            LowStateMsg::decode_cdr(&wire[..100]),
            Err(CodecError::Length {
                expected: 2092,
                got: 100,
                ..
            })
        ));
        assert!(matches!(
            LowCmdMsg::decode_cdr(&wire),
            Err(CodecError::Length {
                message: "LowCmd_",
                ..
            })
        ));
    }

    #[test]
    fn the_link_drops_corrupt_states_and_copies_mode_machine_into_commands() {
        let mut link = RobotLink::new();
        let mut state = crate::LowState::default();
        let cmd = LowCommand {
            tick: 1,
            mode: Mode::Enabled,
            motors: core::array::from_fn(|_| MotorCommand {
                kd: 8.0,
                ..Default::default()
            }),
        };
        let mut out = [0u8; 4 + LOW_CMD_PAYLOAD];
        // No command before the first valid state.
        assert_eq!(link.command(&cmd, &mut out), None);
        let mut s = sample_state();
        s.mode_machine = 6;
        s.seal();
        let mut wire = [0u8; 4 + LOW_STATE_PAYLOAD];
        s.encode_cdr(&mut wire);
        // A corrupted copy is counted and dropped: nothing reaches the state, no command yet.
        let mut bad = wire;
        bad[4 + 72 + 56 * 3] ^= 0x01;
        assert!(link.on_state(&bad, 7, &mut state).is_err());
        assert_eq!((link.dropped(), link.received()), (1, 0));
        assert_eq!(state, crate::LowState::default());
        assert_eq!(link.command(&cmd, &mut out), None);
        // The valid state arrives: its values, and mode_machine 6 in every command.
        link.on_state(&wire, 7, &mut state).unwrap();
        assert_eq!(state.motors[3].q_rad, s.motor_state[3].q);
        assert_eq!(state.imu.acc_m_s2[2], 9.81);
        assert_eq!(
            (state.tick, state.stamp_ns, state.base.valid),
            (123_456, 7, 0)
        );
        // What safety needs: temperatures, error words, the remote, the robot type and tick.
        assert_eq!(
            (
                state.motors[3].temp_casing_c,
                state.motors[3].temp_winding_c
            ),
            (30, 35)
        );
        assert_eq!(state.motors[3].error_code, 0);
        assert_eq!(
            state.robot,
            crate::RobotStatus {
                robot_tick: 123_456,
                remote_buttons: button::START,
                mode_machine: 6,
                reported: 1,
            }
        );
        link.command(&cmd, &mut out).unwrap();
        let sent = LowCmdMsg::decode_cdr(&out).unwrap();
        assert_eq!(sent.mode_machine, 6);
        assert_eq!(sent.motor_cmd[0].kd, 8.0);
        assert_eq!(
            remote_buttons(&link.last().unwrap().wireless_remote),
            button::START
        );
    }

    mod properties {
        use super::super::*;
        use proptest::prelude::*;

        fn f() -> impl Strategy<Value = f32> {
            // Any bit pattern but NaN (NaN ≠ NaN would fail the equality, not the codec).
            any::<u32>()
                .prop_map(f32::from_bits)
                .prop_filter("not NaN", |x| !x.is_nan())
        }

        prop_compose! {
            fn motor_state()(mode in any::<u8>(), v in proptest::array::uniform6(f()),
                t in any::<[i16; 2]>(), w in any::<[u32; 7]>()) -> MotorStateMsg {
                MotorStateMsg { mode, q: v[0], dq: v[1], ddq: v[2], tau_est: v[3],
                    temperature: t, vol: v[4], sensor: [w[0], w[1]], motorstate: w[2],
                    reserve: [w[3], w[4], w[5], w[6]] }
            }
        }

        prop_compose! {
            fn low_state()(version in any::<[u32; 2]>(), pr in any::<u8>(), mm in any::<u8>(),
                tick in any::<u32>(), imu in proptest::array::uniform13(f()), temp in any::<i16>(),
                motors in proptest::collection::vec(motor_state(), MOTOR_SLOTS),
                remote in proptest::collection::vec(any::<u8>(), WIRELESS_REMOTE_LEN),
                reserve in any::<[u32; 4]>()) -> LowStateMsg {
                let mut s = LowStateMsg { version, mode_pr: pr, mode_machine: mm, tick,
                    reserve, ..LowStateMsg::default() };
                s.imu_state = ImuStateMsg {
                    quaternion: [imu[0], imu[1], imu[2], imu[3]],
                    gyroscope: [imu[4], imu[5], imu[6]],
                    accelerometer: [imu[7], imu[8], imu[9]],
                    rpy: [imu[10], imu[11], imu[12]],
                    temperature: temp,
                };
                s.motor_state.copy_from_slice(&motors);
                s.wireless_remote.copy_from_slice(&remote);
                s.seal();
                s
            }
        }

        proptest! {
            #[test]
            fn state_encode_decode_round_trips(s in low_state()) {
                let mut wire = [0u8; 4 + LOW_STATE_PAYLOAD];
                s.encode_cdr(&mut wire);
                prop_assert_eq!(LowStateMsg::decode_cdr(&wire), Ok(s));
                let mut img = [0u8; LOW_STATE_SIZE];
                s.to_c_image(&mut img);
                prop_assert!(verify(&img));
                prop_assert_eq!(LowStateMsg::from_c_image(&img), s);
            }

            #[test]
            fn command_encode_decode_round_trips(mm in any::<u8>(), q in proptest::collection::vec(f(), MOTOR_SLOTS), kd in f()) {
                let mut c = LowCmdMsg { mode_machine: mm, ..LowCmdMsg::default() };
                for (m, q) in c.motor_cmd.iter_mut().zip(&q) {
                    m.mode = 1;
                    m.q = *q;
                    m.kd = kd;
                }
                c.seal();
                let mut wire = [0u8; 4 + LOW_CMD_PAYLOAD];
                c.encode_cdr(&mut wire);
                prop_assert_eq!(LowCmdMsg::decode_cdr(&wire), Ok(c));
            }

            /// Mutated messages (bytes flipped anywhere, or cut/extended) never panic the
            /// decoders; a flip inside the payload is caught by the CRC unless it hits padding.
            #[test]
            fn the_decoders_never_panic_on_mutated_messages(
                s in low_state(),
                flips in proptest::collection::vec((0usize..4 + LOW_STATE_PAYLOAD, 1u8..=255), 1..8),
                cut in 0usize..4 + LOW_STATE_PAYLOAD + 8,
            ) {
                let mut wire = [0u8; 4 + LOW_STATE_PAYLOAD];
                s.encode_cdr(&mut wire);
                let mut m = wire.to_vec();
                for (at, x) in &flips {
                    m[*at] ^= x;
                }
                let _ = LowStateMsg::decode_cdr(&m);
                let _ = LowCmdMsg::decode_cdr(&m);
                let mut resized = wire.to_vec();
                resized.resize(cut, 0xAB);
                let _ = LowStateMsg::decode_cdr(&resized);
                let _ = LowCmdMsg::decode_cdr(&resized[..cut.min(1004)]);
                if let Ok(d) = LowStateMsg::decode_cdr(&m) {
                    // What decodes is consistent with its CRC (flips that land only in the
                    // payload's padding bytes, which carry no field, decode to the original).
                    prop_assert_eq!(d.compute_crc(), d.crc);
                    prop_assert_eq!(d, s);
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The `unitree_hg` messages with every field, their C memory image (what the CRC covers) and
// their XCDR1 little-endian wire encoding (what DDS carries).

/// Size of the `LowCmd_` XCDR1 payload (after the 4-byte encapsulation header).
pub const LOW_CMD_PAYLOAD: usize = 1000;
/// Size of the `LowState_` XCDR1 payload (after the 4-byte encapsulation header).
pub const LOW_STATE_PAYLOAD: usize = 2088;
/// The XCDR1 little-endian encapsulation header (`CDR_LE`, options 0).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Length of `wireless_remote`.
pub const WIRELESS_REMOTE_LEN: usize = 40;

/// `MotorCmd_`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorCmdMsg {
    /// 1 enable, 0 disable.
    pub mode: u8,
    /// Position target, rad.
    pub q: f32,
    /// Velocity target, rad/s.
    pub dq: f32,
    /// Feed-forward torque, N·m.
    pub tau: f32,
    /// Position gain, N·m/rad.
    pub kp: f32,
    /// Velocity gain, N·m·s/rad.
    pub kd: f32,
    /// Reserved.
    pub reserve: u32,
}

/// `LowCmd_`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowCmdMsg {
    /// 0 PR (serial pitch/roll), 1 AB.
    pub mode_pr: u8,
    /// The robot type, copied from the latest state.
    pub mode_machine: u8,
    /// The motor slots.
    pub motor_cmd: [MotorCmdMsg; MOTOR_SLOTS],
    /// Reserved.
    pub reserve: [u32; 4],
    /// CRC over the C image (see [`LowCmdMsg::seal`]).
    pub crc: u32,
}

impl Default for LowCmdMsg {
    fn default() -> Self {
        LowCmdMsg {
            mode_pr: 0,
            mode_machine: 0,
            motor_cmd: [MotorCmdMsg::default(); MOTOR_SLOTS],
            reserve: [0; 4],
            crc: 0,
        }
    }
}

/// `IMUState_`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuStateMsg {
    /// Orientation, **wxyz**.
    pub quaternion: [f32; 4],
    /// Angular velocity, body frame, rad/s.
    pub gyroscope: [f32; 3],
    /// Specific force, body frame, m/s².
    pub accelerometer: [f32; 3],
    /// Roll, pitch, yaw, rad.
    pub rpy: [f32; 3],
    /// Temperature, °C.
    pub temperature: i16,
}

/// `MotorState_`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorStateMsg {
    /// Mode.
    pub mode: u8,
    /// Position, rad.
    pub q: f32,
    /// Velocity, rad/s.
    pub dq: f32,
    /// Acceleration, rad/s².
    pub ddq: f32,
    /// Estimated torque, N·m.
    pub tau_est: f32,
    /// Temperatures, °C: `[0]` casing, `[1]` winding.
    pub temperature: [i16; 2],
    /// Voltage, V.
    pub vol: f32,
    /// Sensor words.
    pub sensor: [u32; 2],
    /// Error code (nonzero: an error).
    pub motorstate: u32,
    /// Reserved.
    pub reserve: [u32; 4],
}

/// `LowState_`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowStateMsg {
    /// Version words.
    pub version: [u32; 2],
    /// 0 PR, 1 AB.
    pub mode_pr: u8,
    /// The robot type (copy into every command).
    pub mode_machine: u8,
    /// The robot's tick.
    pub tick: u32,
    /// Pelvis IMU.
    pub imu_state: ImuStateMsg,
    /// The motor slots.
    pub motor_state: [MotorStateMsg; MOTOR_SLOTS],
    /// The wireless remote (bytes 2–3: buttons, see [`remote_buttons`]).
    pub wireless_remote: [u8; WIRELESS_REMOTE_LEN],
    /// Reserved.
    pub reserve: [u32; 4],
    /// CRC over the C image.
    pub crc: u32,
}

impl Default for LowStateMsg {
    fn default() -> Self {
        LowStateMsg {
            version: [0; 2],
            mode_pr: 0,
            mode_machine: 0,
            tick: 0,
            imu_state: ImuStateMsg::default(),
            motor_state: [MotorStateMsg::default(); MOTOR_SLOTS],
            wireless_remote: [0; WIRELESS_REMOTE_LEN],
            reserve: [0; 4],
            crc: 0,
        }
    }
}

/// A decoding failure (small and `Copy`, for `no_std` callers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CodecError {
    /// The buffer has the wrong length for the message.
    Length {
        /// Which message.
        message: &'static str,
        /// Expected bytes (header + payload).
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// The encapsulation header is not XCDR1 little-endian.
    Encapsulation {
        /// Which message.
        message: &'static str,
        /// The header found.
        header: [u8; 4],
    },
    /// The CRC does not match the C image of the decoded fields.
    Crc {
        /// Which message.
        message: &'static str,
        /// The CRC carried.
        carried: u32,
        /// The CRC computed.
        computed: u32,
    },
}

impl core::fmt::Display for CodecError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CodecError::Length {
                message,
                expected,
                got,
            } => write!(f, "{message}: {got} bytes, expected {expected}"),
            CodecError::Encapsulation { message, header } => {
                write!(
                    f,
                    "{message}: encapsulation {header:02x?} is not XCDR1 little-endian"
                )
            }
            CodecError::Crc {
                message,
                carried,
                computed,
            } => write!(
                f,
                "{message}: CRC {carried:#010x} carried, {computed:#010x} computed"
            ),
        }
    }
}

/// Writes primitives at explicit offsets (the C image) or at a cursor with XCDR1 alignment
/// (each primitive aligned to its size from the payload's start).
struct Writer<'a> {
    buf: &'a mut [u8],
    at: usize,
    /// XCDR1 alignment at the cursor (false: the caller positions every field).
    cdr: bool,
}

impl Writer<'_> {
    fn put(&mut self, bytes: &[u8]) {
        let n = bytes.len();
        if self.cdr && n > 1 {
            self.at = self.at.next_multiple_of(n);
        }
        self.buf[self.at..self.at + n].copy_from_slice(bytes);
        self.at += n;
    }
    fn u8(&mut self, v: u8) {
        self.put(&[v]);
    }
    fn u32(&mut self, v: u32) {
        self.put(&v.to_le_bytes());
    }
    fn i16(&mut self, v: i16) {
        self.put(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.put(&v.to_le_bytes());
    }
    /// C layout: move to an absolute offset.
    fn seek(&mut self, at: usize) {
        self.at = at;
    }
}

/// Reads what [`Writer`] writes.
struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
    cdr: bool,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        if self.cdr && N > 1 {
            self.at = self.at.next_multiple_of(N);
        }
        let mut out = [0u8; N];
        out.copy_from_slice(&self.buf[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn seek(&mut self, at: usize) {
        self.at = at;
    }
}

impl LowCmdMsg {
    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.mode_pr);
        w.u8(self.mode_machine);
        for (i, m) in self.motor_cmd.iter().enumerate() {
            if !w.cdr {
                w.seek(4 + 28 * i);
            }
            w.u8(m.mode);
            if !w.cdr {
                w.seek(4 + 28 * i + 4);
            }
            for v in [m.q, m.dq, m.tau, m.kp, m.kd] {
                w.f32(v);
            }
            w.u32(m.reserve);
        }
        for r in self.reserve {
            w.u32(r);
        }
        w.u32(self.crc);
    }

    fn read(r: &mut Reader<'_>) -> LowCmdMsg {
        let mut m = LowCmdMsg {
            mode_pr: r.u8(),
            mode_machine: r.u8(),
            ..LowCmdMsg::default()
        };
        for (i, c) in m.motor_cmd.iter_mut().enumerate() {
            if !r.cdr {
                r.seek(4 + 28 * i);
            }
            c.mode = r.u8();
            if !r.cdr {
                r.seek(4 + 28 * i + 4);
            }
            c.q = r.f32();
            c.dq = r.f32();
            c.tau = r.f32();
            c.kp = r.f32();
            c.kd = r.f32();
            c.reserve = r.u32();
        }
        for v in &mut m.reserve {
            *v = r.u32();
        }
        m.crc = r.u32();
        m
    }

    /// The C memory image (1004 bytes, zero padding): what the CRC covers.
    pub fn to_c_image(&self, out: &mut [u8; LOW_CMD_SIZE]) {
        out.fill(0);
        self.write(&mut Writer {
            buf: out,
            at: 0,
            cdr: false,
        });
    }

    /// The CRC of the C image (every word but the trailing `crc`).
    pub fn compute_crc(&self) -> u32 {
        let mut img = [0u8; LOW_CMD_SIZE];
        self.to_c_image(&mut img);
        crc32(&img[..LOW_CMD_SIZE - 4])
    }

    /// Set `crc` from the fields.
    pub fn seal(&mut self) {
        self.crc = self.compute_crc();
    }

    /// The XCDR1 serialized form: the encapsulation header and the 1000-byte payload.
    pub fn encode_cdr(&self, out: &mut [u8; 4 + LOW_CMD_PAYLOAD]) {
        out.fill(0);
        out[..4].copy_from_slice(&CDR_LE_HEADER);
        self.write(&mut Writer {
            buf: &mut out[4..],
            at: 0,
            cdr: true,
        });
    }

    /// Decode an XCDR1 serialized `LowCmd_` and check its CRC against its C image.
    pub fn decode_cdr(bytes: &[u8]) -> Result<LowCmdMsg, CodecError> {
        let message = "LowCmd_";
        let payload = check_frame(message, bytes, LOW_CMD_PAYLOAD)?;
        let m = LowCmdMsg::read(&mut Reader {
            buf: payload,
            at: 0,
            cdr: true,
        });
        let computed = m.compute_crc();
        if computed != m.crc {
            return Err(CodecError::Crc {
                message,
                carried: m.crc,
                computed,
            });
        }
        Ok(m)
    }

    /// A command as `LowCmd_` (PR mode), with the robot's `mode_machine`, sealed.
    pub fn from_command(cmd: &LowCommand, mode_machine: u8) -> LowCmdMsg {
        let mut m = LowCmdMsg {
            mode_machine,
            ..LowCmdMsg::default()
        };
        let mode = match cmd.mode {
            Mode::Enabled => 1,
            Mode::Disabled => 0,
        };
        for (slot, c) in m.motor_cmd.iter_mut().zip(&cmd.motors) {
            *slot = MotorCmdMsg {
                mode,
                q: c.q_target_rad,
                dq: c.dq_target_rad_s,
                tau: c.tau_ff_nm,
                kp: c.kp,
                kd: c.kd,
                reserve: 0,
            };
        }
        m.seal();
        m
    }
}

impl LowCmdMsg {
    /// The command the motor slots carry (the first 29 slots, motor order), answering state
    /// `tick`: what a simulated robot applies. A slot with `mode` 0 is unpowered, so the
    /// command is [`Mode::Disabled`] unless every used slot is enabled.
    pub fn to_command(&self, tick: u64) -> LowCommand {
        let enabled = self.motor_cmd[..g1_model::NUM_JOINTS]
            .iter()
            .all(|m| m.mode == 1);
        LowCommand {
            tick,
            mode: if enabled {
                Mode::Enabled
            } else {
                Mode::Disabled
            },
            motors: core::array::from_fn(|i| {
                let m = &self.motor_cmd[i];
                crate::MotorCommand {
                    q_target_rad: m.q,
                    dq_target_rad_s: m.dq,
                    kp: m.kp,
                    kd: m.kd,
                    tau_ff_nm: m.tau,
                }
            }),
        }
    }
}

impl LowStateMsg {
    /// A state as the robot publishes it, sealed: joints, IMU (roll/pitch/yaw from the
    /// quaternion), temperatures and error words from `s`, the robot type and tick, and the
    /// remote's button bits (bytes 2–3 of `wireless_remote`).
    pub fn from_state(s: &crate::LowState, mode_machine: u8, tick: u32, buttons: u16) -> Self {
        let mut m = LowStateMsg {
            version: [1, 0],
            mode_machine,
            tick,
            ..LowStateMsg::default()
        };
        let [w, x, y, z] = s.imu.quat_wxyz;
        let roll = libm::atan2f(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y));
        let pitch = libm::asinf((2.0 * (w * y - z * x)).clamp(-1.0, 1.0));
        let yaw = libm::atan2f(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z));
        m.imu_state = ImuStateMsg {
            quaternion: s.imu.quat_wxyz,
            gyroscope: s.imu.gyro_rad_s,
            accelerometer: s.imu.acc_m_s2,
            rpy: [roll, pitch, yaw],
            temperature: 40,
        };
        for (o, j) in m.motor_state.iter_mut().zip(&s.motors) {
            *o = MotorStateMsg {
                mode: 1,
                q: j.q_rad,
                dq: j.dq_rad_s,
                tau_est: j.tau_est_nm,
                temperature: [j.temp_casing_c, j.temp_winding_c],
                vol: 48.0,
                motorstate: j.error_code,
                ..MotorStateMsg::default()
            };
        }
        let b = buttons.to_le_bytes();
        m.wireless_remote[2] = b[0];
        m.wireless_remote[3] = b[1];
        m.seal();
        m
    }
}

/// The payload of a serialized message after checking its length and encapsulation.
fn check_frame<'a>(
    message: &'static str,
    bytes: &'a [u8],
    payload: usize,
) -> Result<&'a [u8], CodecError> {
    if bytes.len() != 4 + payload {
        return Err(CodecError::Length {
            message,
            expected: 4 + payload,
            got: bytes.len(),
        });
    }
    let header = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if header != CDR_LE_HEADER {
        return Err(CodecError::Encapsulation { message, header });
    }
    Ok(&bytes[4..])
}

impl LowStateMsg {
    fn write(&self, w: &mut Writer<'_>) {
        for v in self.version {
            w.u32(v);
        }
        w.u8(self.mode_pr);
        w.u8(self.mode_machine);
        if !w.cdr {
            w.seek(12);
        }
        w.u32(self.tick);
        let imu = &self.imu_state;
        for v in imu
            .quaternion
            .iter()
            .chain(&imu.gyroscope)
            .chain(&imu.accelerometer)
            .chain(&imu.rpy)
        {
            w.f32(*v);
        }
        w.i16(imu.temperature);
        for (i, m) in self.motor_state.iter().enumerate() {
            if !w.cdr {
                w.seek(72 + 56 * i);
            }
            w.u8(m.mode);
            if !w.cdr {
                w.seek(72 + 56 * i + 4);
            }
            for v in [m.q, m.dq, m.ddq, m.tau_est] {
                w.f32(v);
            }
            w.i16(m.temperature[0]);
            w.i16(m.temperature[1]);
            w.f32(m.vol);
            w.u32(m.sensor[0]);
            w.u32(m.sensor[1]);
            w.u32(m.motorstate);
            for r in m.reserve {
                w.u32(r);
            }
        }
        if !w.cdr {
            w.seek(2032);
        }
        for b in self.wireless_remote {
            w.u8(b);
        }
        for r in self.reserve {
            w.u32(r);
        }
        w.u32(self.crc);
    }

    fn read(r: &mut Reader<'_>) -> LowStateMsg {
        let mut m = LowStateMsg::default();
        for v in &mut m.version {
            *v = r.u32();
        }
        m.mode_pr = r.u8();
        m.mode_machine = r.u8();
        if !r.cdr {
            r.seek(12);
        }
        m.tick = r.u32();
        let imu = &mut m.imu_state;
        for v in imu
            .quaternion
            .iter_mut()
            .chain(&mut imu.gyroscope)
            .chain(&mut imu.accelerometer)
            .chain(&mut imu.rpy)
        {
            *v = r.f32();
        }
        imu.temperature = r.i16();
        for (i, s) in m.motor_state.iter_mut().enumerate() {
            if !r.cdr {
                r.seek(72 + 56 * i);
            }
            s.mode = r.u8();
            if !r.cdr {
                r.seek(72 + 56 * i + 4);
            }
            s.q = r.f32();
            s.dq = r.f32();
            s.ddq = r.f32();
            s.tau_est = r.f32();
            s.temperature = [r.i16(), r.i16()];
            s.vol = r.f32();
            s.sensor = [r.u32(), r.u32()];
            s.motorstate = r.u32();
            for v in &mut s.reserve {
                *v = r.u32();
            }
        }
        if !r.cdr {
            r.seek(2032);
        }
        for b in &mut m.wireless_remote {
            *b = r.u8();
        }
        for v in &mut m.reserve {
            *v = r.u32();
        }
        m.crc = r.u32();
        m
    }

    /// The C memory image (2092 bytes, zero padding): what the CRC covers.
    pub fn to_c_image(&self, out: &mut [u8; LOW_STATE_SIZE]) {
        out.fill(0);
        self.write(&mut Writer {
            buf: out,
            at: 0,
            cdr: false,
        });
    }

    /// The fields of a C image.
    pub fn from_c_image(img: &[u8; LOW_STATE_SIZE]) -> LowStateMsg {
        LowStateMsg::read(&mut Reader {
            buf: img,
            at: 0,
            cdr: false,
        })
    }

    /// The CRC of the C image (every word but the trailing `crc`).
    pub fn compute_crc(&self) -> u32 {
        let mut img = [0u8; LOW_STATE_SIZE];
        self.to_c_image(&mut img);
        crc32(&img[..LOW_STATE_SIZE - 4])
    }

    /// Set `crc` from the fields.
    pub fn seal(&mut self) {
        self.crc = self.compute_crc();
    }

    /// The XCDR1 serialized form: the encapsulation header and the 2088-byte payload.
    pub fn encode_cdr(&self, out: &mut [u8; 4 + LOW_STATE_PAYLOAD]) {
        out.fill(0);
        out[..4].copy_from_slice(&CDR_LE_HEADER);
        self.write(&mut Writer {
            buf: &mut out[4..],
            at: 0,
            cdr: true,
        });
    }

    /// Decode an XCDR1 serialized `LowState_` and check its CRC against its C image (a state
    /// with a bad CRC is an error: the caller counts and drops it).
    pub fn decode_cdr(bytes: &[u8]) -> Result<LowStateMsg, CodecError> {
        let message = "LowState_";
        let payload = check_frame(message, bytes, LOW_STATE_PAYLOAD)?;
        let m = LowStateMsg::read(&mut Reader {
            buf: payload,
            at: 0,
            cdr: true,
        });
        let computed = m.compute_crc();
        if computed != m.crc {
            return Err(CodecError::Crc {
                message,
                carried: m.crc,
                computed,
            });
        }
        Ok(m)
    }
}

/// The remote's button bits (`wireless_remote` bytes 2–3, little-endian): R1 bit 0, L1 1,
/// Start 2, Select 3, R2 4, L2 5, F1 6, F2 7, A 8, B 9, X 10, Y 11, up 12, right 13, down 14,
/// left 15.
pub fn remote_buttons(wireless_remote: &[u8; WIRELESS_REMOTE_LEN]) -> u16 {
    u16::from_le_bytes([wireless_remote[2], wireless_remote[3]])
}

/// Bits of [`remote_buttons`].
pub mod button {
    /// R1.
    pub const R1: u16 = 1 << 0;
    /// L1.
    pub const L1: u16 = 1 << 1;
    /// Start.
    pub const START: u16 = 1 << 2;
    /// Select.
    pub const SELECT: u16 = 1 << 3;
    /// R2.
    pub const R2: u16 = 1 << 4;
    /// L2.
    pub const L2: u16 = 1 << 5;
    /// F1.
    pub const F1: u16 = 1 << 6;
    /// F2.
    pub const F2: u16 = 1 << 7;
    /// A.
    pub const A: u16 = 1 << 8;
    /// B.
    pub const B: u16 = 1 << 9;
    /// X.
    pub const X: u16 = 1 << 10;
    /// Y.
    pub const Y: u16 = 1 << 11;
    /// Up.
    pub const UP: u16 = 1 << 12;
    /// Right.
    pub const RIGHT: u16 = 1 << 13;
    /// Down.
    pub const DOWN: u16 = 1 << 14;
    /// Left.
    pub const LEFT: u16 = 1 << 15;
}
