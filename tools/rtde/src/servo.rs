//! The servo program: the URScript a bridge uploads (port 30002) so that the robot follows
//! joint targets written to its RTDE input registers with `servoj`, and the register protocol
//! both sides agree on.
//!
//! Registers (24..=29 are the range UR leaves to external RTDE clients):
//!
//! | register | direction | meaning |
//! |---|---|---|
//! | `input_double_register_24`..`29` | client → robot | target joint positions, rad |
//! | `input_int_register_24` | client → robot | target counter: the client increments it with every new target |
//! | `input_int_register_25` | client → robot | [`COMMAND_SERVO`] follow the targets, [`COMMAND_STOP`] decelerate to a stop (`stopj`) and wait, [`COMMAND_FREEDRIVE`] stop, then freedrive (`freedrive_mode()`) until the command changes (`end_freedrive_mode()`: the arm holds where it was let go) |
//! | `output_int_register_24` | robot → client | the counter of the last target the program applied |
//! | `output_int_register_25` | robot → client | 1 while the arm is in freedrive, else 0 |
//!
//! The program's first line is [`MARKER`]; the simulator runs a script with it natively and
//! refuses any other, and reads the parameters from the second line ([`ServoParams::parse`]).

/// The first line of the program, with its protocol version.
pub const MARKER: &str = "# isochron servo program v2";
/// First target register (doubles, six in a row).
pub const TARGET_REGISTER: usize = 24;
/// The counter register (int).
pub const COUNTER_REGISTER: usize = 24;
/// The command register (int).
pub const COMMAND_REGISTER: usize = 25;
/// The echo register (output int).
pub const ECHO_REGISTER: usize = 24;
/// The freedrive register (output int): 1 while the arm is in freedrive.
pub const FREEDRIVE_REGISTER: usize = 25;
/// Command: decelerate to a stop and wait.
pub const COMMAND_STOP: i32 = 0;
/// Command: follow the targets.
pub const COMMAND_SERVO: i32 = 1;
/// Command: stop, then freedrive (teach mode) while the command stays.
pub const COMMAND_FREEDRIVE: i32 = 2;

/// The input fields a bridge sets up, in this order: six targets, counter, command.
pub fn input_fields() -> Vec<String> {
    let mut v: Vec<String> = (0..6).map(|i| format!("input_double_register_{}", TARGET_REGISTER + i)).collect();
    v.push(format!("input_int_register_{COUNTER_REGISTER}"));
    v.push(format!("input_int_register_{COMMAND_REGISTER}"));
    v
}

/// `servoj`'s parameters and `stopj`'s deceleration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoParams {
    /// How long each `servoj` call blocks, s (the servo period: 0.002 at 500 Hz).
    pub period_s: f64,
    /// `lookahead_time`, s: UR's range is 0.03..0.2; longer smooths more and lags more.
    pub lookahead_s: f64,
    /// `gain`: UR's range is 100..2000; higher tracks tighter.
    pub gain: f64,
    /// `stopj` deceleration, rad/s².
    pub stop_decel: f64,
}

impl Default for ServoParams {
    fn default() -> Self {
        Self { period_s: 0.002, lookahead_s: 0.1, gain: 300.0, stop_decel: 3.0 }
    }
}

impl ServoParams {
    /// Checks the ranges URScript accepts, naming the parameter.
    pub fn validate(&self) -> Result<(), String> {
        let check = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} = {v} is outside [{lo}, {hi}]"))
            }
        };
        check("servo period_s", self.period_s, 0.002, 0.1)?;
        check("servo lookahead_s", self.lookahead_s, 0.03, 0.2)?;
        check("servo gain", self.gain, 100.0, 2000.0)?;
        check("servo stop_decel", self.stop_decel, 0.1, 40.0)
    }

    /// The parameter line of the program (its second line).
    fn line(&self) -> String {
        format!(
            "# params: period_s={} lookahead_s={} gain={} stop_decel={}",
            self.period_s, self.lookahead_s, self.gain, self.stop_decel
        )
    }

    /// Reads the parameters back from a program (the simulator's side); None if `script` is not
    /// the servo program.
    pub fn parse(script: &str) -> Option<Result<Self, String>> {
        let mut lines = script.lines().map(str::trim).filter(|l| !l.is_empty());
        if lines.next()? != MARKER {
            return None;
        }
        let params = lines.next().and_then(|l| l.strip_prefix("# params:"));
        let Some(params) = params else { return Some(Err("the servo program lacks its '# params:' line".into())) };
        let mut p = ServoParams::default();
        for kv in params.split_whitespace() {
            let Some((k, v)) = kv.split_once('=') else { return Some(Err(format!("malformed parameter '{kv}'"))) };
            let Ok(v) = v.parse::<f64>() else { return Some(Err(format!("parameter {k} = '{v}' is not a number"))) };
            match k {
                "period_s" => p.period_s = v,
                "lookahead_s" => p.lookahead_s = v,
                "gain" => p.gain = v,
                "stop_decel" => p.stop_decel = v,
                other => return Some(Err(format!("unknown parameter '{other}'"))),
            }
        }
        Some(p.validate().map(|()| p))
    }

    /// The URScript program.
    pub fn program(&self) -> String {
        let reads: Vec<String> =
            (0..6).map(|i| format!("read_input_float_register({})", TARGET_REGISTER + i)).collect();
        format!(
            "{MARKER}\n{params}\ndef isochron_servo():\n  textmsg(\"isochron servo program v2 started\")\n  \
             write_output_integer_register({echo}, 0)\n  write_output_integer_register({free}, 0)\n  while True:\n    \
             n = read_input_integer_register({counter})\n    \
             command = read_input_integer_register({command})\n    \
             if command == {servo}:\n      \
             q = [{reads}]\n      \
             servoj(q, 0, 0, {t}, {la}, {gain})\n      \
             write_output_integer_register({echo}, n)\n    \
             elif command == {freedrive}:\n      stopj({decel})\n      freedrive_mode()\n      \
             write_output_integer_register({free}, 1)\n      \
             while read_input_integer_register({command}) == {freedrive}:\n        sync()\n      end\n      \
             end_freedrive_mode()\n      write_output_integer_register({free}, 0)\n    \
             else:\n      stopj({decel})\n      sync()\n    end\n  end\nend\nisochron_servo()\n",
            params = self.line(),
            echo = ECHO_REGISTER,
            free = FREEDRIVE_REGISTER,
            freedrive = COMMAND_FREEDRIVE,
            counter = COUNTER_REGISTER,
            command = COMMAND_REGISTER,
            servo = COMMAND_SERVO,
            reads = reads.join(", "),
            t = self.period_s,
            la = self.lookahead_s,
            gain = self.gain,
            decel = self.stop_decel,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_program_carries_its_marker_and_parameters_and_reads_back() {
        let p = ServoParams { lookahead_s: 0.05, gain: 500.0, ..Default::default() };
        let text = p.program();
        assert!(text.starts_with(MARKER) && text.contains("servoj(q, 0, 0, 0.002, 0.05, 500)"), "{text}");
        assert!(text.contains("read_input_float_register(29)") && text.contains("stopj(3)"), "{text}");
        assert!(text.contains("elif command == 2:\n      stopj(3)\n      freedrive_mode()"), "{text}");
        assert!(text.contains("end_freedrive_mode()\n      write_output_integer_register(25, 0)"), "{text}");
        assert_eq!(ServoParams::parse(&text), Some(Ok(p)));
        assert_eq!(ServoParams::parse("def main():\n  movej([0,0,0,0,0,0])\nend"), None);
        let bad = text.replace("gain=500", "gain=5000");
        assert_eq!(ServoParams::parse(&bad), Some(Err("servo gain = 5000 is outside [100, 2000]".into())));
        assert_eq!(input_fields().len(), 8);
    }
}
