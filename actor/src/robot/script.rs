//! The URScript control program the actor uploads, and the register layout it shares
//! with the actor over RTDE.
//!
//! The program loops once per controller step: it reads a mode, a heartbeat counter and
//! a joint vector from input registers and runs `speedj` (mode 1), one `movej` per new
//! move id (mode 2) or `stopj` (mode 0). Its watchdog stops the arm when the heartbeat
//! has not changed for `watchdog_s` — which covers an actor that hangs, is killed or
//! loses its connection. It echoes the heartbeat and the finished move id in output
//! registers, so the actor can see that the program is alive and that a reset is done.

/// What the control program is asked to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Decelerate to rest (`stopj`).
    Stop = 0,
    /// Follow the joint velocities (`speedj`).
    Speed = 1,
    /// Move to the joint positions once per new move id (`movej`).
    Move = 2,
}

impl Mode {
    /// From the register value (unknown values mean stop).
    pub fn from_register(v: i32) -> Mode {
        match v {
            1 => Mode::Speed,
            2 => Mode::Move,
            _ => Mode::Stop,
        }
    }
}

/// First line of every program this module writes (a comment, for a human reading the
/// controller's log).
pub const HEADER: &str = "# dtppo control program (actor/src/robot/script.rs)";

/// Parameters baked into the control program.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptParams {
    /// Heartbeat age after which the arm is stopped (s).
    pub watchdog_s: f64,
    /// Deceleration of `stopj` (rad/s²).
    pub stop_acc: f64,
    /// First input/output integer register used (mode, heartbeat, move id).
    pub int_base: u32,
    /// First input double register used (6 joint values, acceleration, move time).
    pub double_base: u32,
}

impl Default for ScriptParams {
    fn default() -> Self {
        // Registers 24–47 are the ones Universal Robots leaves to external RTDE clients
        // (0–23 are shared with the fieldbus adapters).
        ScriptParams { watchdog_s: 0.2, stop_acc: 2.0, int_base: 24, double_base: 24 }
    }
}

impl ScriptParams {
    /// RTDE input names, in the order [`crate::robot::client`] writes them.
    pub fn input_names(&self) -> Vec<String> {
        let mut v: Vec<String> = (0..3).map(|i| format!("input_int_register_{}", self.int_base + i)).collect();
        v.extend((0..8).map(|i| format!("input_double_register_{}", self.double_base + i)));
        v
    }

    /// RTDE output names of the echoed heartbeat and the finished move id.
    pub fn echo_names(&self) -> [String; 2] {
        [format!("output_int_register_{}", self.int_base), format!("output_int_register_{}", self.int_base + 1)]
    }

    /// The program text.
    pub fn program(&self) -> String {
        let i = self.int_base;
        let d = self.double_base;
        let joints =
            |_: ()| (0..6).map(|k| format!("read_input_float_register({})", d + k)).collect::<Vec<_>>().join(", ");
        format!(
            "{HEADER}
def dtppo_control():
  WATCHDOG_S = {wd}
  STOP_ACC = {sa}
  INT_BASE = {i}
  DOUBLE_BASE = {d}
  last_seq = read_input_integer_register({i1})
  stale = 0.0
  done_move = read_input_integer_register({i2})
  write_output_integer_register({i1}, done_move)
  while True:
    mode = read_input_integer_register({i})
    seq = read_input_integer_register({i1})
    if seq != last_seq:
      last_seq = seq
      stale = 0.0
    else:
      stale = stale + get_steptime()
    end
    write_output_integer_register({i}, seq)
    if stale > WATCHDOG_S:
      stopj(STOP_ACC)
    elif mode == 1:
      speedj([{j}], read_input_float_register({d6}), get_steptime())
    elif mode == 2 and read_input_integer_register({i2}) != done_move:
      movej([{j}], a=1.4, v=1.05, t=read_input_float_register({d7}))
      done_move = read_input_integer_register({i2})
      write_output_integer_register({i1}, done_move)
    else:
      stopj(STOP_ACC)
    end
  end
end
dtppo_control()
",
            wd = self.watchdog_s,
            sa = self.stop_acc,
            i1 = i + 1,
            i2 = i + 2,
            d6 = d + 6,
            d7 = d + 7,
            j = joints(()),
        )
    }
}

/// A one-line program that stops the arm (sent on exit; replaces the control program).
pub fn stop_program(stop_acc: f64) -> String {
    format!("stopj({stop_acc})\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn program_bakes_in_its_parameters_and_uses_the_registers() {
        let p = ScriptParams { watchdog_s: 0.15, stop_acc: 3.0, int_base: 30, double_base: 26 };
        let text = p.program();
        assert!(text.contains("read_input_integer_register(30)") && text.contains("read_input_float_register(33)"));
        assert!(text.contains("speedj(") && text.contains("stopj(STOP_ACC)") && text.contains("movej("));
        assert!(text.trim_end().ends_with("dtppo_control()"));
        assert_eq!(p.input_names().len(), 11);
        assert_eq!(p.input_names()[10], "input_double_register_33");
        assert!(text.contains("WATCHDOG_S = 0.15") && text.contains("STOP_ACC = 3"));
        crate::robot::urscript::parse(&text).expect("the program parses");
    }
}
