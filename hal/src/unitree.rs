//! Unitree's low-level wire facts for the G1 (`unitree_hg` IDL): the C memory layout of
//! `LowCmd_` (1004 bytes) and its CRC32, and the CRC of `LowState_` (2092 bytes).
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

/// Encode a command as Unitree's `LowCmd_` (serial pitch/roll mode, `mode_pr` = 0), sealed.
pub fn encode_low_cmd(cmd: &LowCommand, mode_machine: u8, out: &mut [u8; LOW_CMD_SIZE]) {
    out.fill(0);
    out[0] = 0; // mode_pr: PR
    out[1] = mode_machine;
    for (i, m) in cmd.motors.iter().enumerate() {
        let at = 4 + 28 * i;
        out[at] = match cmd.mode {
            Mode::Enabled => 1,
            Mode::Disabled => 0,
        };
        for (k, v) in [m.q_target_rad, m.dq_target_rad_s, m.tau_ff_nm, m.kp, m.kd]
            .iter()
            .enumerate()
        {
            out[at + 4 + 4 * k..at + 8 + 4 * k].copy_from_slice(&v.to_le_bytes());
        }
    }
    seal(out);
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
}
