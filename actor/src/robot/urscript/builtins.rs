//! The controller's built-in functions: motion (they consume control cycles), state and
//! kinematics, RTDE registers and the watchdog, digital outputs, messages, maths. A name
//! that is neither a definition nor listed here is a runtime error (`unknown function`),
//! as on the controller; functions of the real controller this emulator does not model
//! (force mode, conveyor tracking, …) say so by name.

use super::ast::Pos;
use super::error::{Flow, error};
use super::robot::{Bank, Digital, Motion, Robot};
use super::thread::{MAX_STRING, Thread};
use super::value::Value;
use crate::robot::kinematics;

/// Arguments of a call, evaluated.
pub struct Args {
    /// Positional.
    pub pos: Vec<Value>,
    /// Named.
    pub named: Vec<(String, Value)>,
    /// Where the call is.
    pub at: Pos,
    /// The function's name.
    pub name: String,
}

impl Args {
    /// Argument `i`, or the one named `name`.
    pub fn get(&self, i: usize, name: &str) -> Option<&Value> {
        self.pos.get(i).or_else(|| self.named.iter().find(|(n, _)| n == name).map(|(_, v)| v))
    }

    /// A required argument.
    pub fn req(&self, i: usize, name: &str) -> Result<&Value, Flow> {
        self.get(i, name).ok_or_else(|| error(self.at, format!("`{}` needs its argument `{name}`", self.name)))
    }

    /// A number argument, or `default` when absent.
    pub fn num(&self, i: usize, name: &str, default: Option<f64>) -> Result<f64, Flow> {
        match (self.get(i, name), default) {
            (None, Some(d)) => Ok(d),
            (None, None) => Err(error(self.at, format!("`{}` needs its argument `{name}`", self.name))),
            (Some(v), _) => v.num().ok_or_else(|| {
                error(self.at, format!("`{}`: argument `{name}` must be a number, not {}", self.name, v.type_name()))
            }),
        }
    }

    /// Six numbers (a pose or a list of six).
    pub fn six(&self, i: usize, name: &str) -> Result<[f64; 6], Flow> {
        let v = self.req(i, name)?;
        v.six().ok_or_else(|| {
            error(self.at, format!("`{}`: argument `{name}` must be a pose or 6 numbers, not {v}", self.name))
        })
    }

    /// An integer argument.
    pub fn int(&self, i: usize, name: &str) -> Result<i64, Flow> {
        match self.req(i, name)? {
            Value::Int(v) => Ok(*v),
            Value::Float(f) if f.fract() == 0.0 && f.is_finite() => Ok(*f as i64),
            Value::Bool(b) => Ok(i64::from(*b)),
            v => Err(error(self.at, format!("`{}`: argument `{name}` must be an integer, not {v}", self.name))),
        }
    }
}

/// Functions of the real controller that this emulator knows but does not model: a call
/// is accepted without effect and logged once per program (`not modelled`), so that a
/// script that uses them (ur_rtde's does) goes on as on a controller. Those that answer
/// answer as a controller would with nothing attached (no contact, freedrive off).
const NOT_MODELLED: [&str; 13] = [
    "force_mode",
    "end_force_mode",
    "freedrive_mode",
    "end_freedrive_mode",
    "get_freedrive_status",
    "teach_mode",
    "end_teach_mode",
    "conveyor_pulse_decode",
    "track_conveyor_linear",
    "tool_contact",
    "enable_external_ft_sensor",
    "ft_rtde_input_enable",
    "set_conveyor_tick_count",
];

/// Built-ins that move the arm (refused in a secondary program).
const MOTIONS: [&str; 11] =
    ["speedj", "speedl", "stopj", "stopl", "movej", "movel", "movep", "servoc", "servoj", "protective_stop", "set_tcp"];

/// A group of built-ins: `Err(Flow::NotBuiltin)` for a name it does not have.
type Group = fn(&mut Thread, &Args) -> Result<Value, Flow>;

/// The groups, asked in order.
const GROUPS: [Group; 5] = [motion, state, settings, io, messages_and_maths];

/// Calls built-in `a.name`: the first group that has it answers.
pub fn call(th: &mut Thread, a: &Args) -> Result<Value, Flow> {
    for group in GROUPS {
        match group(th, a) {
            Err(Flow::NotBuiltin) => {}
            r => return r,
        }
    }
    let robot = std::sync::Arc::clone(&th.sh.robot);
    match a.name.as_str() {
        name if NOT_MODELLED.contains(&name) => {
            if th.sh.first_use(name) {
                robot.log(&format!(
                    "`{name}` is not modelled by this emulator: accepted without effect (docs/robot.md)"
                ));
            }
            Ok(match name {
                "tool_contact" | "get_freedrive_status" => Value::Int(0),
                _ => Value::None,
            })
        }
        name => Err(error(a.at, format!("unknown function `{name}`"))),
    }
}

/// Time and motion: these consume control cycles.
fn motion(th: &mut Thread, a: &Args) -> Result<Value, Flow> {
    let robot = std::sync::Arc::clone(&th.sh.robot);
    let dt = robot.steptime();
    let scale = robot.speed_fraction().clamp(1e-3, 1.0);
    let f = |x: f64| Ok(Value::Float(x));
    match a.name.as_str() {
        // ------------------------------------------------------------ time
        "sync" => {
            th.yield_cycle()?;
            Ok(Value::None)
        }
        "sleep" => {
            let t = a.num(0, "t", None)?;
            for _ in 0..cycles(t, dt) {
                th.yield_cycle()?;
            }
            Ok(Value::None)
        }
        "get_steptime" => f(dt),
        // ------------------------------------------------------------ motion
        name if MOTIONS.contains(&name) && th.sh.secondary => {
            Err(error(a.at, format!("`{name}`: a secondary (`sec`) program cannot move the arm")))
        }
        "speedj" => {
            let qd = a.six(0, "qd")?;
            let acc = a.num(1, "a", Some(1.4))?.abs().max(1e-3);
            let n = cycles(a.num(2, "t", Some(0.0))?, dt);
            let id =
                robot.command(Motion::Speed { qd: qd.map(|v| v * scale), acc: acc * scale * scale, t: n as f64 * dt });
            hold(th, a, id, n)
        }
        "speedl" => {
            let xd = a.six(0, "xd")?;
            let acc = a.num(1, "a", Some(1.2))?.abs().max(1e-3);
            let n = cycles(a.num(2, "t", Some(0.0))?, dt);
            let acc_rot = a.num(3, "aRot", Some(acc))?.abs().max(1e-3);
            let (acc, acc_rot) = (acc * scale * scale, acc_rot * scale * scale);
            let id = robot.command(Motion::SpeedL { xd: xd.map(|v| v * scale), acc, acc_rot, t: n as f64 * dt });
            hold(th, a, id, n)
        }
        "stopj" => {
            let acc = a.num(0, "a", None)?.abs().max(1e-3);
            let id = robot.command(Motion::Stop { acc });
            wait_done(th, a, id)
        }
        "stopl" => {
            let acc = a.num(0, "a", None)?.abs().max(1e-3);
            let acc_rot = a.num(1, "aRot", Some(acc))?.abs().max(1e-3);
            let id = robot.command(Motion::StopL { acc, acc_rot });
            wait_done(th, a, id)
        }
        "movej" => move_joints(th, a, robot.as_ref(), scale),
        // servoc: the tool to the target at constant speed, like movel (blends not modelled).
        "movel" | "movep" | "servoc" => move_line(th, a, robot.as_ref(), scale),
        "servoj" => {
            let q = a.six(0, "q")?;
            let t = a.num(3, "t", Some(0.002))?.max(dt);
            let id = robot.command(Motion::Servo { q, t });
            hold(th, a, id, cycles(t, dt))
        }
        "protective_stop" => {
            robot.protective_stop();
            // The stop ends the program at the next tick (this thread is then killed).
            for _ in 0..PSTOP_CYCLES {
                th.yield_cycle()?;
            }
            Err(error(a.at, "`protective_stop`: the arm did not stop (an emulator bug; please report)"))
        }
        _ => Err(Flow::NotBuiltin),
    }
}

/// `movej(q, a, v, t)`: to joint positions (or a pose, through the inverse kinematics),
/// rest to rest, its speeds scaled by the speed slider's `scale`.
fn move_joints(th: &mut Thread, a: &Args, robot: &dyn Robot, scale: f64) -> Result<Value, Flow> {
    let now = robot.state();
    let q = match a.req(0, "q")? {
        Value::Pose(p) => kinematics::inverse_near(p, &now.tcp, &now.q)
            .ok_or_else(|| error(a.at, format!("`movej`: no inverse kinematics for {}", Value::Pose(*p))))?,
        v => v.six().ok_or_else(|| error(a.at, format!("`movej` needs a pose or 6 joint positions, not {v}")))?,
    };
    let (acc, vel, t) = (a.num(1, "a", Some(1.4))?, a.num(2, "v", Some(1.05))?, a.num(3, "t", Some(0.0))?);
    let m = Motion::MoveJ { q, acc: acc.abs() * scale * scale, vel: vel.abs() * scale, t: t / scale };
    let id = robot.command(m);
    wait_done(th, a, id)
}

/// `movel`/`movep`/`servoc(pose, a, v, t)`: the tool on a straight line to a pose (or to
/// joint positions' pose), rest to rest, its speeds scaled by the speed slider's `scale`.
fn move_line(th: &mut Thread, a: &Args, robot: &dyn Robot, scale: f64) -> Result<Value, Flow> {
    let now = robot.state();
    let pose = match a.req(0, "pose")? {
        Value::Pose(p) => *p,
        v => kinematics::forward_pose_tcp(
            &v.six().ok_or_else(|| error(a.at, format!("`{}` needs a pose or 6 joints, not {v}", a.name)))?,
            &now.tcp,
        ),
    };
    line_in_reach(&now.q, &now.tcp, &pose).map_err(|m| error(a.at, format!("`{}`: {m}", a.name)))?;
    let (acc, vel, t) = (a.num(1, "a", Some(1.2))?, a.num(2, "v", Some(0.25))?, a.num(3, "t", Some(0.0))?);
    let t = if a.name == "movel" { t } else { 0.0 };
    let id =
        robot.command(Motion::MoveL { pose, acc: acc.abs() * scale * scale, vel: vel.abs() * scale, t: t / scale });
    wait_done(th, a, id)
}

/// State and kinematics.
fn state(th: &mut Thread, a: &Args) -> Result<Value, Flow> {
    let robot = std::sync::Arc::clone(&th.sh.robot);
    let f = |x: f64| Ok(Value::Float(x));
    match a.name.as_str() {
        // ------------------------------------------------------------ state
        "get_actual_joint_positions" => Ok(Value::joints(robot.state().q)),
        "get_actual_joint_speeds" => Ok(Value::joints(robot.state().qd)),
        "get_target_joint_positions" => Ok(Value::joints(robot.state().target_q)),
        "get_target_joint_speeds" => Ok(Value::joints(robot.state().target_qd)),
        "get_actual_tcp_pose" => {
            let s = robot.state();
            Ok(Value::Pose(kinematics::forward_pose_tcp(&s.q, &s.tcp)))
        }
        "get_target_tcp_pose" => {
            let s = robot.state();
            Ok(Value::Pose(kinematics::forward_pose_tcp(&s.target_q, &s.tcp)))
        }
        "get_actual_tool_flange_pose" => Ok(Value::Pose(kinematics::forward_pose(&robot.state().q))),
        "get_actual_tcp_speed" => {
            let s = robot.state();
            Ok(Value::List(kinematics::tcp_speed_tcp(&s.q, &s.qd, &s.tcp).iter().map(|&x| Value::Float(x)).collect()))
        }
        "get_target_tcp_speed" => {
            let s = robot.state();
            let v = kinematics::tcp_speed_tcp(&s.target_q, &s.target_qd, &s.tcp);
            Ok(Value::List(v.iter().map(|&x| Value::Float(x)).collect()))
        }
        "get_target_waypoint" => {
            let s = robot.state();
            Ok(Value::Pose(robot.waypoint().unwrap_or_else(|| kinematics::forward_pose_tcp(&s.target_q, &s.tcp))))
        }
        "get_actual_joint_positions_history" => {
            let steps = if a.get(0, "steps").is_some() { a.int(0, "steps")? } else { 0 };
            if steps < 0 {
                return Err(error(
                    a.at,
                    format!("`get_actual_joint_positions_history`: steps must be ≥ 0, not {steps}"),
                ));
            }
            Ok(Value::joints(robot.history(usize::try_from(steps).unwrap_or(usize::MAX))))
        }
        "get_tool_accelerometer_reading" => {
            let s = robot.state();
            let g = kinematics::gravity_in_tool(&s.q, &s.tcp);
            Ok(Value::List(g.iter().map(|&x| Value::Float(x)).collect()))
        }
        "get_tcp_force" | "get_joint_torques" | "get_actual_tcp_force" => Ok(Value::joints([0.0; 6])),
        "get_tcp_offset" => Ok(Value::Pose(robot.state().tcp)),
        "get_forward_kin" => {
            let s = robot.state();
            let q = match a.get(0, "q") {
                Some(v) => v.six().ok_or_else(|| error(a.at, format!("`get_forward_kin` needs 6 joints, not {v}")))?,
                None => s.q,
            };
            let tcp = if a.get(1, "tcp").is_some() { a.six(1, "tcp")? } else { s.tcp };
            Ok(Value::Pose(kinematics::forward_pose_tcp(&q, &tcp)))
        }
        "get_inverse_kin" | "get_inverse_kin_has_solution" => {
            let s = robot.state();
            let x = a.six(0, "x")?;
            let near = if a.get(1, "qnear").is_some() { a.six(1, "qnear")? } else { s.q };
            let pe = a.num(2, "maxPositionError", Some(1e-10))?.max(1e-9);
            let oe = a.num(3, "maxOrientationError", Some(1e-10))?.max(1e-9);
            let tcp = if a.get(4, "tcp").is_some() { a.six(4, "tcp")? } else { s.tcp };
            let sol = kinematics::inverse_near(&x, &tcp, &near).filter(|q| {
                let e = kinematics::pose_error(&kinematics::forward_pose_tcp(q, &tcp), &x);
                e.fixed_rows::<3>(0).norm() <= pe && e.fixed_rows::<3>(3).norm() <= oe
            });
            if a.name == "get_inverse_kin_has_solution" {
                return Ok(Value::Bool(sol.is_some()));
            }
            sol.map(Value::joints)
                .ok_or_else(|| error(a.at, format!("get_inverse_kin: no solution for {}", Value::Pose(x))))
        }
        "pose_trans" => Ok(Value::Pose(kinematics::pose_trans(&a.six(0, "p_from")?, &a.six(1, "p_from_to")?))),
        "pose_inv" => Ok(Value::Pose(kinematics::pose_inv(&a.six(0, "p_from")?))),
        "pose_add" => {
            let (p, q) = (a.six(0, "p_1")?, a.six(1, "p_2")?);
            let mut r = kinematics::pose_trans(&[0.0, 0.0, 0.0, q[3], q[4], q[5]], &[0.0, 0.0, 0.0, p[3], p[4], p[5]]);
            (0..3).for_each(|i| r[i] = p[i] + q[i]);
            Ok(Value::Pose(r))
        }
        "pose_sub" => {
            let (p, q) = (a.six(0, "p_to")?, a.six(1, "p_from")?);
            let inv = kinematics::pose_inv(&[0.0, 0.0, 0.0, q[3], q[4], q[5]]);
            let mut r = kinematics::pose_trans(&inv, &[0.0, 0.0, 0.0, p[3], p[4], p[5]]);
            (0..3).for_each(|i| r[i] = p[i] - q[i]);
            Ok(Value::Pose(r))
        }
        "pose_dist" | "point_dist" => {
            let (p, q) = (a.six(0, "p_from")?, a.six(1, "p_to")?);
            f(((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
        }
        _ => Err(Flow::NotBuiltin),
    }
}

/// Safety queries, payload, TCP and other settings.
fn settings(th: &mut Thread, a: &Args) -> Result<Value, Flow> {
    let robot = std::sync::Arc::clone(&th.sh.robot);
    let f = |x: f64| Ok(Value::Float(x));
    match a.name.as_str() {
        "is_within_safety_limits" => {
            let s = robot.state();
            let q = match a.req(0, "pose")? {
                Value::Pose(p) => kinematics::inverse_near(p, &s.tcp, &s.q),
                v => v.six(),
            };
            Ok(Value::Bool(q.is_some_and(|q| robot.safety_violation(&q).is_none())))
        }
        "is_steady" => Ok(Value::Bool(robot.state().qd.iter().all(|v| v.abs() < 1e-4))),
        "set_payload" | "set_payload_mass" | "set_target_payload" => {
            let m = a.num(0, "m", None)?;
            if !(0.0..=100.0).contains(&m) {
                return Err(error(a.at, format!("`{}`: mass {m} kg out of range 0–100", a.name)));
            }
            let cog = match a.get(1, "cog") {
                None => robot.payload().1,
                Some(Value::List(l)) if l.len() == 3 && l.iter().all(|x| x.num().is_some()) => {
                    std::array::from_fn(|i| l[i].num().unwrap_or(0.0))
                }
                Some(v) => return Err(error(a.at, format!("`{}`: cog must be a list of 3 numbers, not {v}", a.name))),
            };
            robot.set_payload(m, cog);
            Ok(Value::None)
        }
        "get_target_payload" => f(robot.payload().0),
        "get_target_payload_cog" => Ok(Value::List(robot.payload().1.iter().map(|&x| Value::Float(x)).collect())),
        "get_target_payload_inertia" => Ok(Value::joints([0.0; 6])),
        "set_tcp" => {
            robot.set_tcp(a.six(0, "pose")?);
            Ok(Value::None)
        }
        // Settings without an effect here: gravity and the tool voltage do not change a
        // kinematic arm, and force mode (whose gains these are) is not modelled.
        "set_gravity"
        | "set_tool_voltage"
        | "set_safety_mode_transition_hardness"
        | "force_mode_set_damping"
        | "force_mode_set_gain_scaling"
        | "zero_ftsensor" => Ok(Value::None),
        _ => Err(Flow::NotBuiltin),
    }
}

/// RTDE registers, the watchdog and digital I/O.
fn io(th: &mut Thread, a: &Args) -> Result<Value, Flow> {
    let robot = std::sync::Arc::clone(&th.sh.robot);
    match a.name.as_str() {
        // ------------------------------------------------------------ registers, watchdog
        "read_input_integer_register" => register(th, a, Bank::InputInt),
        "read_input_float_register" => register(th, a, Bank::InputFloat),
        "read_input_boolean_register" => register(th, a, Bank::InputBool),
        "read_output_integer_register" => register(th, a, Bank::OutputInt),
        "read_output_float_register" => register(th, a, Bank::OutputFloat),
        "read_output_boolean_register" => register(th, a, Bank::OutputBool),
        "write_output_integer_register" | "write_output_float_register" | "write_output_boolean_register" => {
            let bank = match a.name.as_str() {
                "write_output_integer_register" => Bank::OutputInt,
                "write_output_float_register" => Bank::OutputFloat,
                _ => Bank::OutputBool,
            };
            let n = a.int(0, "address")?;
            let v = a.req(1, "value")?;
            if !robot.set_register(bank, n, v) {
                return Err(error(
                    a.at,
                    format!("`{}`: address {n} out of range or value {v} of the wrong type", a.name),
                ));
            }
            Ok(Value::None)
        }
        "rtde_set_watchdog" => {
            let var = match a.req(0, "variable_name")? {
                Value::Str(s) => s.clone(),
                v => return Err(error(a.at, format!("`rtde_set_watchdog`: variable name must be a string, not {v}"))),
            };
            let hz = a.num(1, "min_frequency", None)?;
            let action = match a.get(2, "action") {
                Some(Value::Str(s)) => s.clone(),
                _ => "pause".into(),
            };
            robot.set_watchdog(&var, hz, &action).map_err(|m| error(a.at, m))?;
            Ok(Value::None)
        }
        // ------------------------------------------------------------ digital I/O
        "set_standard_digital_out" | "set_configurable_digital_out" | "set_tool_digital_out" => {
            let n = a.int(0, "n")?;
            let b = a.req(1, "b")?.truth().ok_or_else(|| error(a.at, format!("`{}`: b must be a boolean", a.name)))?;
            if !robot.set_digital_out(group(&a.name), n, b) {
                return Err(error(a.at, format!("`{}`: output {n} does not exist", a.name)));
            }
            Ok(Value::None)
        }
        "get_standard_digital_out" | "get_configurable_digital_out" | "get_tool_digital_out" => {
            let n = a.int(0, "n")?;
            robot
                .digital_out(group(&a.name), n)
                .map(Value::Bool)
                .ok_or_else(|| error(a.at, format!("`{}`: output {n} does not exist", a.name)))
        }
        "get_standard_digital_in" | "get_configurable_digital_in" | "get_tool_digital_in" => Ok(Value::Bool(false)),
        _ => Err(Flow::NotBuiltin),
    }
}

/// Messages, strings and maths.
fn messages_and_maths(th: &mut Thread, a: &Args) -> Result<Value, Flow> {
    let robot = std::sync::Arc::clone(&th.sh.robot);
    let f = |x: f64| Ok(Value::Float(x));
    let math1 = |g: fn(f64) -> f64| -> Result<Value, Flow> { Ok(Value::Float(g(a.num(0, "f", None)?))) };
    match a.name.as_str() {
        // ------------------------------------------------------------ messages
        "textmsg" => {
            let s = a.pos.iter().map(ToString::to_string).collect::<String>();
            robot.log(&format!("textmsg: {s}"));
            Ok(Value::None)
        }
        "popup" => {
            robot.log(&format!("popup: {}", a.get(0, "s").map(ToString::to_string).unwrap_or_default()));
            Ok(Value::None)
        }
        "to_str" | "str_cat" => {
            let mut out = String::new();
            for v in &a.pos {
                out.push_str(&v.to_string());
                if out.len() > MAX_STRING {
                    break;
                }
            }
            th.bounded(Value::Str(out), a.at)
        }
        "str_len" => match a.req(0, "s")? {
            Value::Str(s) => Ok(Value::Int(s.chars().count() as i64)),
            v => Err(error(a.at, format!("`str_len` needs a string, not {v}"))),
        },
        // ------------------------------------------------------------ maths
        "sin" => math1(f64::sin),
        "cos" => math1(f64::cos),
        "tan" => math1(f64::tan),
        "asin" => math1(f64::asin),
        "acos" => math1(f64::acos),
        "atan" => math1(f64::atan),
        "sqrt" => {
            let x = a.num(0, "f", None)?;
            if x < 0.0 {
                return Err(error(a.at, format!("sqrt of a negative number ({x})")));
            }
            f(x.sqrt())
        }
        "fabs" => math1(f64::abs),
        "d2r" => math1(f64::to_radians),
        "r2d" => math1(f64::to_degrees),
        "log" => math1(f64::ln),
        "floor" => Ok(Value::Int(a.num(0, "f", None)?.floor() as i64)),
        "ceil" => Ok(Value::Int(a.num(0, "f", None)?.ceil() as i64)),
        "round" => Ok(Value::Int(a.num(0, "f", None)?.round() as i64)),
        "atan2" => f(a.num(0, "y", None)?.atan2(a.num(1, "x", None)?)),
        "pow" => f(a.num(0, "base", None)?.powf(a.num(1, "exponent", None)?)),
        "norm" => match a.req(0, "a")? {
            Value::Int(v) => Ok(Value::Int(v.abs())),
            Value::Float(v) => f(v.abs()),
            v => {
                let l: Option<Vec<f64>> = match v {
                    Value::Pose(p) => Some(p.to_vec()),
                    Value::List(l) => l.iter().map(Value::num).collect(),
                    _ => None,
                };
                let l = l.ok_or_else(|| error(a.at, format!("`norm` needs numbers, not {v}")))?;
                f(l.iter().map(|x| x * x).sum::<f64>().sqrt())
            }
        },
        "length" => match a.req(0, "v")? {
            Value::List(l) => Ok(Value::Int(l.len() as i64)),
            Value::Pose(_) => Ok(Value::Int(6)),
            Value::Str(s) => Ok(Value::Int(s.chars().count() as i64)),
            v => Err(error(a.at, format!("`length` needs a list, not {v}"))),
        },
        "to_num" => match a.req(0, "s")? {
            Value::Str(s) => s
                .trim()
                .parse::<i64>()
                .map(Value::Int)
                .or_else(|_| s.trim().parse::<f64>().map(Value::Float))
                .map_err(|_| error(a.at, format!("`to_num`: `{s}` is not a number"))),
            v => v.num().map(Value::Float).ok_or_else(|| error(a.at, format!("`to_num` needs a string, not {v}"))),
        },
        "binary_list_to_integer" => match a.req(0, "l")? {
            Value::List(l) => Ok(Value::Int(
                l.iter().enumerate().filter(|(_, b)| b.truth() == Some(true)).map(|(i, _)| 1i64 << i.min(62)).sum(),
            )),
            v => Err(error(a.at, format!("`binary_list_to_integer` needs a list, not {v}"))),
        },
        "integer_to_binary_list" => {
            let x = a.int(0, "x")?;
            Ok(Value::List((0..32).map(|i| Value::Bool(x >> i & 1 == 1)).collect()))
        }
        _ => Err(Flow::NotBuiltin),
    }
}

/// Control cycles in `t` seconds (at least one).
pub fn cycles(t: f64, dt: f64) -> u64 {
    if t.is_finite() && t > 0.0 { ((t / dt) - 1e-9).ceil().max(1.0) as u64 } else { 1 }
}

/// Whether the straight line from the TCP now to `goal` stays in the arm's reach: the
/// inverse kinematics solved along it from joints `q`, a branch followed step by step.
pub fn line_in_reach(q: &[f64; 6], tcp: &[f64; 6], goal: &[f64; 6]) -> Result<(), String> {
    let from = kinematics::forward_pose_tcp(q, tcp);
    let mut near = *q;
    for i in 1..=LINE_SAMPLES {
        let p = kinematics::interpolate_pose(&from, goal, i as f64 / LINE_SAMPLES as f64);
        near = kinematics::inverse_near(&p, tcp, &near)
            .ok_or_else(|| format!("the line to {} leaves the arm's reach", Value::Pose(*goal)))?;
    }
    Ok(())
}

/// Cycles `protective_stop()` waits for the stop to end its program.
const PSTOP_CYCLES: usize = 8;

/// Points of a line checked before a linear move starts.
const LINE_SAMPLES: usize = 64;

/// Holds a velocity or servo command for `n` cycles (a motion error ends the program).
fn hold(th: &mut Thread, a: &Args, id: u64, n: u64) -> Result<Value, Flow> {
    for _ in 0..n {
        th.yield_cycle()?;
        if let Some(e) = th.sh.robot.motion_error(id) {
            return Err(error(a.at, format!("`{}`: {e}", a.name)));
        }
    }
    Ok(Value::None)
}

/// Yields until motion `id` is over (at least one cycle).
fn wait_done(th: &mut Thread, a: &Args, id: u64) -> Result<Value, Flow> {
    loop {
        th.yield_cycle()?;
        if let Some(e) = th.sh.robot.motion_error(id) {
            return Err(error(a.at, format!("`{}`: {e}", a.name)));
        }
        if th.sh.robot.motion_done(id) {
            return Ok(Value::None);
        }
    }
}

fn register(th: &Thread, a: &Args, bank: Bank) -> Result<Value, Flow> {
    let n = a.int(0, "address")?;
    th.sh.robot.register(bank, n).ok_or_else(|| error(a.at, format!("`{}`: address {n} out of range", a.name)))
}

fn group(name: &str) -> Digital {
    if name.contains("configurable") {
        Digital::Configurable
    } else if name.contains("tool") {
        Digital::Tool
    } else {
        Digital::Standard
    }
}
