//! The standard RTDE field names and their types (UR's RTDE guide, e-series), and the codes of
//! robot mode, safety mode and runtime state.
//!
//! The tables hold what the simulator serves and the bridge reads; a name outside them is
//! answered [`crate::protocol::NOT_FOUND`] by the simulator, as a controller answers a name it
//! does not know.

use crate::protocol::FieldType;

/// Number of int and double registers on each side (0..=47 in the guide's general-purpose
/// range; 24..=47 are the ones left to external clients by convention).
pub const REGISTERS: usize = 48;
/// The bit registers an RTDE client may address one by one: 64..=127.
pub const BIT_REGISTERS: std::ops::RangeInclusive<usize> = 64..=127;

/// Output fields (controller → client) without a register number.
pub const OUTPUTS: &[(&str, FieldType)] = &[
    ("timestamp", FieldType::Double),
    ("target_q", FieldType::Vector6d),
    ("target_qd", FieldType::Vector6d),
    ("target_current", FieldType::Vector6d),
    ("target_moment", FieldType::Vector6d),
    ("actual_q", FieldType::Vector6d),
    ("actual_qd", FieldType::Vector6d),
    ("actual_current", FieldType::Vector6d),
    ("actual_TCP_pose", FieldType::Vector6d),
    ("actual_TCP_speed", FieldType::Vector6d),
    ("actual_TCP_force", FieldType::Vector6d),
    ("target_TCP_pose", FieldType::Vector6d),
    ("target_TCP_speed", FieldType::Vector6d),
    ("actual_execution_time", FieldType::Double),
    ("robot_mode", FieldType::Int32),
    ("joint_mode", FieldType::Vector6Int32),
    ("safety_mode", FieldType::Int32),
    ("safety_status", FieldType::Int32),
    ("speed_scaling", FieldType::Double),
    ("target_speed_fraction", FieldType::Double),
    ("runtime_state", FieldType::Uint32),
    ("robot_status_bits", FieldType::Uint32),
    ("safety_status_bits", FieldType::Uint32),
    ("output_bit_registers0_to_31", FieldType::Uint32),
    ("output_bit_registers32_to_63", FieldType::Uint32),
    ("input_bit_registers0_to_31", FieldType::Uint32),
    ("input_bit_registers32_to_63", FieldType::Uint32),
];

/// Input fields (client → controller) without a register number.
pub const INPUTS: &[(&str, FieldType)] = &[
    ("speed_slider_mask", FieldType::Uint32),
    ("speed_slider_fraction", FieldType::Double),
    ("input_bit_registers0_to_31", FieldType::Uint32),
    ("input_bit_registers32_to_63", FieldType::Uint32),
];

/// A numbered register: `<side>_<kind>_register_<n>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Register {
    /// `int_register_n`, INT32.
    Int(usize),
    /// `double_register_n`, DOUBLE.
    Double(usize),
    /// `bit_register_n` (64..=127), BOOL.
    Bit(usize),
}

impl Register {
    /// The register's type.
    pub fn field_type(self) -> FieldType {
        match self {
            Register::Int(_) => FieldType::Int32,
            Register::Double(_) => FieldType::Double,
            Register::Bit(_) => FieldType::Bool,
        }
    }
}

/// Parses `<prefix>_int_register_n`, `<prefix>_double_register_n`, `<prefix>_bit_register_n`.
pub fn register(name: &str, prefix: &str) -> Option<Register> {
    let rest = name.strip_prefix(prefix)?.strip_prefix('_')?;
    let (kind, n) = rest.rsplit_once("_register_")?;
    // No leading zeros or signs: "input_int_register_07" is not a register.
    if n.is_empty() || (n.len() > 1 && n.starts_with('0')) || !n.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: usize = n.parse().ok()?;
    match kind {
        "int" if n < REGISTERS => Some(Register::Int(n)),
        "double" if n < REGISTERS => Some(Register::Double(n)),
        "bit" if BIT_REGISTERS.contains(&n) => Some(Register::Bit(n)),
        _ => None,
    }
}

/// The type of output `name`, if the tables know it.
pub fn output_type(name: &str) -> Option<FieldType> {
    OUTPUTS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .or_else(|| register(name, "output").or_else(|| register(name, "input")).map(Register::field_type))
}

/// The type of input `name`, if the tables know it.
pub fn input_type(name: &str) -> Option<FieldType> {
    INPUTS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .or_else(|| register(name, "input").map(Register::field_type))
}

/// `robot_mode` values.
pub mod robot_mode {
    /// No controller.
    pub const NO_CONTROLLER: i32 = -1;
    /// Disconnected.
    pub const DISCONNECTED: i32 = 0;
    /// Confirm safety.
    pub const CONFIRM_SAFETY: i32 = 1;
    /// Booting.
    pub const BOOTING: i32 = 2;
    /// Power off.
    pub const POWER_OFF: i32 = 3;
    /// Power on (brakes engaged).
    pub const POWER_ON: i32 = 4;
    /// Idle (brakes released).
    pub const IDLE: i32 = 5;
    /// Backdrive.
    pub const BACKDRIVE: i32 = 6;
    /// Running.
    pub const RUNNING: i32 = 7;
}

/// `safety_mode` values.
pub mod safety_mode {
    /// Normal.
    pub const NORMAL: i32 = 1;
    /// Reduced.
    pub const REDUCED: i32 = 2;
    /// Protective stop.
    pub const PROTECTIVE_STOP: i32 = 3;
    /// Recovery.
    pub const RECOVERY: i32 = 4;
    /// Safeguard stop.
    pub const SAFEGUARD_STOP: i32 = 5;
    /// System emergency stop.
    pub const SYSTEM_EMERGENCY_STOP: i32 = 6;
    /// Robot emergency stop.
    pub const ROBOT_EMERGENCY_STOP: i32 = 7;
    /// Violation.
    pub const VIOLATION: i32 = 8;
    /// Fault.
    pub const FAULT: i32 = 9;
}

/// `runtime_state` values (the program's state).
pub mod runtime_state {
    /// Stopping.
    pub const STOPPING: u32 = 0;
    /// Stopped.
    pub const STOPPED: u32 = 1;
    /// Playing.
    pub const PLAYING: u32 = 2;
    /// Pausing.
    pub const PAUSING: u32 = 3;
    /// Paused.
    pub const PAUSED: u32 = 4;
    /// Resuming.
    pub const RESUMING: u32 = 5;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registers_and_standard_names_have_their_guide_types() {
        assert_eq!(output_type("actual_q"), Some(FieldType::Vector6d));
        assert_eq!(output_type("robot_mode"), Some(FieldType::Int32));
        assert_eq!(output_type("output_double_register_47"), Some(FieldType::Double));
        assert_eq!(output_type("input_int_register_24"), Some(FieldType::Int32), "inputs read back as outputs");
        assert_eq!(input_type("input_bit_register_64"), Some(FieldType::Bool));
        assert_eq!(input_type("input_bit_register_63"), None);
        assert_eq!(input_type("input_double_register_48"), None);
        assert_eq!(input_type("input_int_register_07"), None);
        assert_eq!(input_type("output_int_register_1"), None, "outputs are not inputs");
        assert_eq!(output_type("actual_joy"), None);
    }
}
