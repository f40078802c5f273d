//! The RTDE server (protocol v2): output recipes streamed after each controller tick at
//! the rate asked for, input recipes with ids 1, 2, 3 … per connection (each kept,
//! selected by the id in a data package), and the variables of UR's RTDE guide that a
//! UR5 has, each with its type and the value the emulated arm has.

use std::collections::HashMap;
use std::io::{BufReader, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::config::Series;
use super::state::{Input, Pending, REGISTERS, ROBOT_IDLE, ROBOT_RUNNING, RunState, Shared, World, lock};
use crate::robot::client::{SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP};
use crate::robot::kinematics;
use crate::robot::rtde::{self, Recipe, Reply, Request, Slot, TextMessage, Value};

/// Most input recipes one connection may set up.
const MAX_INPUT_RECIPES: usize = 255;

/// An output variable's value from the emulator's state.
type Output = fn(&World) -> Value;

/// Whether the arm is powered (running or idle).
fn powered(w: &World) -> bool {
    w.robot_mode == ROBOT_RUNNING || w.robot_mode == ROBOT_IDLE
}

/// The output variables of UR's RTDE guide that a UR5 has, by name, with the controllers
/// that have them; the registers are [`register_value`]. Currents, voltages and
/// temperatures are plausible constants (no motor model).
const OUTPUTS: &[(&[&str], Series, Output)] = &[
    (&["timestamp"], Series::Both, |w| Value::Double(w.time)),
    (&["target_q"], Series::Both, |w| Value::Vector6d(w.target_q)),
    (&["target_qd"], Series::Both, |w| Value::Vector6d(w.target_qd)),
    (&["target_qdd"], Series::Both, |w| Value::Vector6d(w.qdd)),
    (&["target_current", "actual_current"], Series::Both, |w| Value::Vector6d(current(w))),
    (&["target_moment"], Series::Both, |_| Value::Vector6d([0.0; 6])),
    (&["actual_q"], Series::Both, |w| Value::Vector6d(w.q)),
    (&["actual_qd"], Series::Both, |w| Value::Vector6d(w.qd)),
    (&["actual_qdd"], Series::ESeries, |w| Value::Vector6d(w.qdd)),
    (&["actual_current_window"], Series::Both, |_| Value::Vector6d([0.5; 6])),
    (&["joint_control_output"], Series::Both, |_| Value::Vector6d([0.0; 6])),
    (&["actual_TCP_pose"], Series::Both, |w| Value::Vector6d(kinematics::forward_pose_tcp(&w.q, &w.tcp))),
    (&["actual_TCP_speed"], Series::Both, |w| Value::Vector6d(kinematics::tcp_speed_tcp(&w.q, &w.qd, &w.tcp))),
    (&["actual_TCP_force", "ft_raw_wrench"], Series::Both, |_| Value::Vector6d([0.0; 6])),
    (&["target_TCP_pose"], Series::Both, |w| Value::Vector6d(kinematics::forward_pose_tcp(&w.target_q, &w.tcp))),
    (&["target_TCP_speed"], Series::Both, |w| {
        Value::Vector6d(kinematics::tcp_speed_tcp(&w.target_q, &w.target_qd, &w.tcp))
    }),
    (&["tcp_offset"], Series::Both, |w| Value::Vector6d(w.tcp)),
    (&["actual_digital_input_bits"], Series::Both, |_| Value::Uint64(0)),
    (&["actual_digital_output_bits"], Series::Both, |w| {
        Value::Uint64(
            u64::from(w.digital.standard) | u64::from(w.digital.configurable) << 8 | u64::from(w.digital.tool) << 16,
        )
    }),
    (&["joint_temperatures"], Series::Both, |_| Value::Vector6d([35.0; 6])),
    (&["actual_execution_time"], Series::Both, |_| Value::Double(0.3)),
    (&["robot_mode"], Series::Both, |w| Value::Int32(w.robot_mode)),
    (&["joint_mode"], Series::Both, |w| {
        Value::Vector6Int32(
            [if w.robot_mode == ROBOT_RUNNING {
                253 // JOINT_RUNNING_MODE
            } else if powered(w) {
                255 // JOINT_IDLE_MODE
            } else {
                239 // JOINT_POWER_OFF_MODE
            }; 6],
        )
    }),
    (&["safety_mode"], Series::Both, |w| Value::Int32(w.safety_mode)),
    (&["safety_status"], Series::ESeries, |w| Value::Int32(w.safety_mode)),
    (&["actual_tool_accelerometer"], Series::Both, |w| Value::Vector3d(kinematics::gravity_in_tool(&w.q, &w.tcp))),
    // The trajectory limiter's own scaling (the slider is `target_speed_fraction`; a
    // client multiplies the two): the arm here is never slowed by a limit.
    (&["speed_scaling"], Series::Both, |w| {
        Value::Double(if powered(w) && w.safety_mode != SAFETY_PROTECTIVE_STOP { 1.0 } else { 0.0 })
    }),
    (&["target_speed_fraction"], Series::Both, |w| Value::Double(w.speed_slider)),
    (&["actual_momentum"], Series::Both, |_| Value::Double(0.0)),
    (&["actual_main_voltage"], Series::Both, |_| Value::Double(48.0)),
    (&["actual_robot_voltage"], Series::Both, |w| Value::Double(if powered(w) { 48.0 } else { 0.0 })),
    (&["actual_robot_current"], Series::Both, |w| {
        Value::Double(if powered(w) { 0.8 + current(w).iter().map(|c| c.abs()).sum::<f64>() * 0.1 } else { 0.0 })
    }),
    (&["actual_joint_voltage"], Series::Both, |w| Value::Vector6d([if powered(w) { 47.5 } else { 0.0 }; 6])),
    (&["runtime_state"], Series::Both, |w| Value::Uint32(w.runtime_state())),
    (&["elbow_position"], Series::Both, |w| Value::Vector3d(kinematics::elbow(&w.q))),
    (&["elbow_velocity"], Series::Both, |w| {
        let dt = 1e-4;
        let q1: [f64; 6] = std::array::from_fn(|j| w.q[j] + w.qd[j] * dt);
        let (a, b) = (kinematics::elbow(&w.q), kinematics::elbow(&q1));
        Value::Vector3d(std::array::from_fn(|i| (b[i] - a[i]) / dt))
    }),
    (&["robot_status_bits"], Series::Both, |w| {
        Value::Uint32(u32::from(powered(w)) | u32::from(w.run_state == RunState::Playing) << 1)
    }),
    (&["safety_status_bits"], Series::Both, |w| {
        Value::Uint32(if w.safety_mode == SAFETY_PROTECTIVE_STOP {
            1 << 2 | 1 << 10 // protective stopped, stopped due to safety
        } else if w.safety_mode == SAFETY_NORMAL {
            1 // normal mode
        } else {
            0
        })
    }),
    (&["analog_io_types"], Series::Both, |_| Value::Uint32(0)),
    (&["standard_analog_input0", "standard_analog_input1"], Series::Both, |_| Value::Double(0.0)),
    (&["standard_analog_output0"], Series::Both, |w| Value::Double(w.analog_out[0])),
    (&["standard_analog_output1"], Series::Both, |w| Value::Double(w.analog_out[1])),
    (&["io_current"], Series::Both, |_| Value::Double(0.05)),
    (&["euromap67_input_bits", "euromap67_output_bits"], Series::Both, |_| Value::Uint32(0)),
    (&["euromap67_24V_voltage", "euromap67_24V_current"], Series::Both, |_| Value::Double(0.0)),
    (&["tool_mode"], Series::Both, |_| Value::Uint32(253)),
    (&["tool_analog_input_types"], Series::Both, |_| Value::Uint32(0)),
    (&["tool_analog_input0", "tool_analog_input1"], Series::Both, |_| Value::Double(0.0)),
    (&["tool_output_voltage"], Series::Both, |_| Value::Int32(0)),
    (&["tool_output_current"], Series::Both, |_| Value::Double(0.0)),
    (&["tool_temperature"], Series::Both, |_| Value::Double(33.0)),
    (&["tcp_force_scalar"], Series::Both, |_| Value::Double(0.0)),
    (&["output_bit_registers0_to_31"], Series::Both, |w| Value::Uint32(w.bits_out as u32)),
    (&["output_bit_registers32_to_63"], Series::Both, |w| Value::Uint32((w.bits_out >> 32) as u32)),
    (&["input_bit_registers0_to_31"], Series::Both, |w| Value::Uint32(w.bits_in as u32)),
    (&["input_bit_registers32_to_63"], Series::Both, |w| Value::Uint32((w.bits_in >> 32) as u32)),
    (&["tool_output_mode"], Series::ESeries, |_| Value::Uint8(0)),
    (&["tool_digital_output0_mode", "tool_digital_output1_mode"], Series::ESeries, |_| Value::Uint8(1)),
    (&["payload"], Series::Both, |w| Value::Double(w.payload.0)),
    (&["payload_cog"], Series::Both, |w| Value::Vector3d(w.payload.1)),
    (&["payload_inertia"], Series::Both, |_| Value::Vector6d([0.0; 6])),
    (&["script_control_line"], Series::Both, |w| Value::Uint32(w.script_line)),
    (&["joint_position_deviation_ratio", "collision_detection_ratio"], Series::ESeries, |_| Value::Double(0.0)),
    (&["speed_slider_fraction"], Series::Both, |w| Value::Double(w.speed_slider)),
];

/// The value of output variable `name`, or `None` when the controller has no such
/// variable: a named variable of [`OUTPUTS`] this controller has, else a register.
pub(super) fn output_value(sh: &Shared, w: &World, name: &str) -> Option<Value> {
    match OUTPUTS.iter().find(|(names, series, _)| names.contains(&name) && series.on(&sh.cfg)) {
        Some((_, _, value)) => Some(value(w)),
        None => register_value(w, name),
    }
}

/// The value of register variable `name` (`output_int_register_N`, …), if it is one.
fn register_value(w: &World, name: &str) -> Option<Value> {
    let reg = |prefix: &str| name.strip_prefix(prefix).and_then(|n| n.parse::<usize>().ok()).filter(|&n| n < REGISTERS);
    let bit =
        |prefix: &str| name.strip_prefix(prefix).and_then(|n| n.parse::<u32>().ok()).filter(|n| (64..128).contains(n));
    Some(if let Some(n) = reg("output_int_register_") {
        Value::Int32(w.int_out[n])
    } else if let Some(n) = reg("output_double_register_") {
        Value::Double(w.double_out[n])
    } else if let Some(n) = reg("input_int_register_") {
        Value::Int32(w.int_in[n])
    } else if let Some(n) = reg("input_double_register_") {
        Value::Double(w.double_in[n])
    } else if let Some(n) = bit("output_bit_register_") {
        Value::Bool(w.bits_out >> n & 1 == 1)
    } else if let Some(n) = bit("input_bit_register_") {
        Value::Bool(w.bits_in >> n & 1 == 1)
    } else {
        return None;
    })
}

/// Joint currents (A): a holding current plus a share proportional to acceleration.
fn current(w: &World) -> [f64; 6] {
    std::array::from_fn(|j| 0.3 + 0.5 * w.qdd[j].abs().min(10.0))
}

/// The input variable `name`, if the controller has it.
pub(super) fn input_slot(name: &str) -> Option<Input> {
    let reg = |prefix: &str| name.strip_prefix(prefix).and_then(|n| n.parse::<usize>().ok()).filter(|&n| n < REGISTERS);
    Some(match name {
        "input_bit_registers0_to_31" => Input::Bits(0),
        "input_bit_registers32_to_63" => Input::Bits(32),
        "speed_slider_mask" => Input::SliderMask,
        "speed_slider_fraction" => Input::Slider,
        "standard_digital_output_mask" => Input::Mask("standard_digital_output_mask"),
        "configurable_digital_output_mask" => Input::Mask("configurable_digital_output_mask"),
        "tool_digital_output_mask" => Input::Mask("tool_digital_output_mask"),
        "standard_analog_output_mask" => Input::Mask("standard_analog_output_mask"),
        "standard_digital_output" => Input::StandardOut,
        "configurable_digital_output" => Input::ConfigurableOut,
        "tool_digital_output" => Input::ToolOut,
        "standard_analog_output_type" => Input::AnalogType,
        "standard_analog_output_0" => Input::Analog(0),
        "standard_analog_output_1" => Input::Analog(1),
        "external_force_torque" => Input::ExternalForce,
        _ => {
            if let Some(n) = reg("input_int_register_") {
                Input::Int(n)
            } else if let Some(n) = reg("input_double_register_") {
                Input::Double(n)
            } else if let Some(n) = name
                .strip_prefix("input_bit_register_")
                .and_then(|n| n.parse::<u32>().ok())
                .filter(|n| (64..128).contains(n))
            {
                Input::Bit(n)
            } else {
                return None;
            }
        }
    })
}

fn masked(old: u8, value: u8, mask: u32) -> u8 {
    (old & !(mask as u8)) | (value & mask as u8)
}

/// Applies the input packages received since the last cycle, in order (the controller
/// calls this at the start of each cycle).
pub(super) fn apply_pending(w: &mut World) {
    let now = w.time;
    for Pending(values) in std::mem::take(&mut w.pending_inputs) {
        let mut changed = false;
        for (slot, name, v) in values {
            changed |= apply(w, slot, v);
            w.input_written.insert(name, now);
        }
        if changed {
            w.last_input_change = now;
        }
    }
}

/// Applies one input value; returns whether it changed anything.
fn apply(w: &mut World, slot: Input, v: Value) -> bool {
    let before = (w.int_in, w.double_in, w.bits_in, w.speed_slider, w.digital.standard, w.digital.configurable);
    let before_tool = (w.digital.tool, w.analog_out);
    match (slot, v) {
        (Input::Int(n), Value::Int32(x)) => w.int_in[n] = x,
        (Input::Double(n), Value::Double(x)) => w.double_in[n] = x,
        (Input::Bits(lo), Value::Uint32(x)) => {
            w.bits_in = (w.bits_in & !(u128::from(u32::MAX) << lo)) | u128::from(x) << lo;
        }
        (Input::Bit(n), Value::Bool(b)) => w.bits_in = (w.bits_in & !(1u128 << n)) | u128::from(b) << n,
        (Input::SliderMask, Value::Uint32(m)) => {
            w.masks.insert("speed_slider_mask", m);
        }
        (Input::Slider, Value::Double(x)) if w.masks.get("speed_slider_mask").is_some_and(|m| m & 1 == 1) => {
            w.speed_slider = x.clamp(0.0, 1.0);
        }
        (Input::Mask(name), Value::Uint8(m)) => {
            w.masks.insert(name, u32::from(m));
        }
        (Input::StandardOut, Value::Uint8(x)) => {
            let m = w.masks.get("standard_digital_output_mask").copied().unwrap_or(0);
            w.digital.standard = masked(w.digital.standard, x, m);
        }
        (Input::ConfigurableOut, Value::Uint8(x)) => {
            let m = w.masks.get("configurable_digital_output_mask").copied().unwrap_or(0);
            w.digital.configurable = masked(w.digital.configurable, x, m);
        }
        (Input::ToolOut, Value::Uint8(x)) => {
            let m = w.masks.get("tool_digital_output_mask").copied().unwrap_or(0) & 0b11;
            w.digital.tool = masked(w.digital.tool, x, m);
        }
        (Input::Analog(n), Value::Double(x))
            if w.masks.get("standard_analog_output_mask").is_some_and(|m| m >> n & 1 == 1) =>
        {
            w.analog_out[n] = x;
        }
        _ => {}
    }
    before != (w.int_in, w.double_in, w.bits_in, w.speed_slider, w.digital.standard, w.digital.configurable)
        || before_tool != (w.digital.tool, w.analog_out)
}

struct InputRecipe {
    names: Vec<String>,
    slots: Vec<Input>,
    recipe: Recipe,
}

struct Session {
    out_names: Vec<String>,
    out_recipe: Option<Recipe>,
    inputs: HashMap<u8, InputRecipe>,
    frequency: f64,
    started: bool,
}

fn text(message: String, level: u8) -> Reply {
    Reply::Text(TextMessage { message, source: "RTDE".into(), level })
}

/// The names a client asked for: ur_rtde and others end the list with a comma, and a
/// controller ignores the empty name after it.
fn names_asked(mut names: Vec<String>) -> Vec<String> {
    while names.last().is_some_and(|n| n.trim().is_empty()) {
        names.pop();
    }
    names
}

pub(super) fn session(sh: &Arc<Shared>, s: TcpStream, id: usize) {
    let Ok(mut writer) = s.try_clone() else { return };
    let session = Arc::new(Mutex::new(Session {
        out_names: Vec::new(),
        out_recipe: None,
        inputs: HashMap::new(),
        frequency: 0.0,
        started: false,
    }));
    let done = Arc::new(AtomicBool::new(false));
    // Socket writes of both halves go through one lock so packages never interleave.
    // Lock order: session, then world; never the other way round.
    let write_lock = Arc::new(Mutex::new(()));
    // The streaming half: one package per output period, right after a controller tick.
    let streamer = {
        let (sh, session, done, write_lock) =
            (Arc::clone(sh), Arc::clone(&session), Arc::clone(&done), Arc::clone(&write_lock));
        let Ok(mut out) = s.try_clone() else { return };
        std::thread::Builder::new().name(format!("ur5-stream-{id}")).spawn(move || {
            let mut last_sent = f64::NEG_INFINITY;
            while !done.load(Ordering::SeqCst) && !sh.stop.load(Ordering::SeqCst) {
                let (started, frequency, names, recipe) = {
                    let Ok(ss) = session.lock() else { break };
                    (ss.started, ss.frequency, ss.out_names.clone(), ss.out_recipe.clone())
                };
                let bytes = {
                    let w = lock(&sh);
                    let w =
                        sh.tick.wait_timeout(w, Duration::from_millis(100)).map_or_else(|e| e.into_inner().0, |r| r.0);
                    let period = 1.0 / frequency.clamp(1e-3, f64::from(sh.cfg.rate_hz));
                    // Half a tick of slack absorbs the float sum in `time`.
                    let Some(recipe) = recipe.filter(|_| started) else { continue };
                    if w.time - last_sent < period - 0.5 / f64::from(sh.cfg.rate_hz) {
                        continue;
                    }
                    let values: Option<Vec<Value>> = names.iter().map(|n| output_value(&sh, &w, n)).collect();
                    last_sent = w.time;
                    values.and_then(|v| recipe.encode(&v).ok()).and_then(|d| Reply::Data(d).encode().ok())
                };
                if let Some(b) = bytes {
                    let ok = write_lock.lock().map(|_g| out.write_all(&b).is_ok()).unwrap_or(false);
                    if !ok {
                        break;
                    }
                }
            }
        })
    };
    let Ok(streamer) = streamer else { return };
    let mut reader = BufReader::new(s);
    loop {
        let bytes = match rtde::read_package(&mut reader) {
            Ok(b) => b,
            Err(rtde::ReadError::Io(_)) => break,
            Err(rtde::ReadError::Rtde(e)) => {
                // The stream is out of step: say why, then drop the client.
                tracing::warn!(client = id, "RTDE package refused, closing the connection: {e}");
                if let Ok(b) = text(format!("bad package: {e}"), TextMessage::ERROR).encode() {
                    let _ = writer.write_all(&b);
                }
                break;
            }
        };
        let reply = match Request::decode(&bytes) {
            Ok(req) => handle(sh, &session, id, req),
            Err(e) => {
                tracing::warn!(client = id, "RTDE package refused: {e}");
                Some(text(format!("package refused: {e}"), TextMessage::ERROR))
            }
        };
        if let Some(r) = reply
            && let Ok(b) = r.encode()
        {
            let ok = write_lock.lock().map(|_g| writer.write_all(&b).is_ok()).unwrap_or(false);
            if !ok {
                break;
            }
        }
    }
    done.store(true, Ordering::SeqCst);
    let _ = writer.shutdown(std::net::Shutdown::Both);
    let _ = streamer.join();
    lock(sh).inputs_held.retain(|_, holder| *holder != id);
}

fn handle(sh: &Shared, session: &Mutex<Session>, id: usize, req: Request) -> Option<Reply> {
    let mut ss = session.lock().ok()?;
    match req {
        Request::ProtocolVersion(v) => Some(Reply::ProtocolVersion { accepted: v == rtde::PROTOCOL_VERSION }),
        Request::ControllerVersion => {
            let (major, minor, bugfix, build) = sh.cfg.version();
            Some(Reply::ControllerVersion { major, minor, bugfix, build })
        }
        Request::Text(t) => {
            tracing::info!(client = id, "client message: {}", t.message);
            None
        }
        Request::SetupOutputs { frequency, names } => {
            let names = names_asked(names);
            let w = lock(sh);
            let slots: Vec<Slot> = names
                .iter()
                .map(|n| output_value(sh, &w, n).map_or(Slot::NotFound, |v| Slot::Type(v.field_type())))
                .collect();
            let rate = f64::from(sh.cfg.rate_hz);
            let ok = !names.is_empty() && slots.iter().all(|s| matches!(s, Slot::Type(_)));
            let fast = !(frequency > 0.0 && frequency <= rate);
            if !ok || fast {
                let missing: Vec<&str> =
                    names.iter().zip(&slots).filter(|(_, s)| **s == Slot::NotFound).map(|(n, _)| n.as_str()).collect();
                tracing::warn!(
                    client = id,
                    "output recipe refused: frequency {frequency} Hz (allowed (0, {rate}]), unknown variables {missing:?}"
                );
            }
            if fast {
                return Some(Reply::SetupOutputs { recipe_id: 0, slots });
            }
            ss.out_names = names;
            ss.frequency = frequency;
            ss.out_recipe = ok.then(|| Recipe {
                id: 1,
                types: slots.iter().filter_map(|s| if let Slot::Type(t) = s { Some(*t) } else { None }).collect(),
            });
            Some(Reply::SetupOutputs { recipe_id: if ok { 1 } else { 0 }, slots })
        }
        Request::SetupInputs { names } => {
            let names = names_asked(names);
            let mut w = lock(sh);
            let slots: Vec<Slot> = names
                .iter()
                .map(|n| match input_slot(n) {
                    None => Slot::NotFound,
                    Some(_) if w.inputs_held.get(n).is_some_and(|h| *h != id) => Slot::InUse,
                    Some(i) => Slot::Type(i.field_type()),
                })
                .collect();
            let ok = !names.is_empty() && slots.iter().all(|s| matches!(s, Slot::Type(_)));
            if !ok || ss.inputs.len() >= MAX_INPUT_RECIPES {
                tracing::warn!(client = id, ?names, ?slots, "input recipe refused");
                return Some(Reply::SetupInputs { recipe_id: 0, slots });
            }
            for n in &names {
                w.inputs_held.insert(n.clone(), id);
            }
            let recipe_id = ss.inputs.len() as u8 + 1;
            let types = slots.iter().filter_map(|s| if let Slot::Type(t) = s { Some(*t) } else { None }).collect();
            let slots_in = names.iter().filter_map(|n| input_slot(n)).collect();
            ss.inputs
                .insert(recipe_id, InputRecipe { names, slots: slots_in, recipe: Recipe { id: recipe_id, types } });
            Some(Reply::SetupInputs { recipe_id, slots })
        }
        Request::Start => {
            ss.started = ss.out_recipe.is_some() || !ss.inputs.is_empty();
            Some(Reply::Start { accepted: ss.started })
        }
        Request::Pause => {
            ss.started = false;
            Some(Reply::Pause { accepted: true })
        }
        Request::Data(d) => {
            let Some(input) = ss.inputs.get(&d.recipe_id) else {
                let m = format!("RTDE data package for input recipe {} which was not set up: refused", d.recipe_id);
                tracing::warn!(client = id, "{m}");
                return Some(text(m, TextMessage::WARNING));
            };
            match input.recipe.decode(&d) {
                Ok(values) => {
                    // Latched: the controller applies a package whole at the start of its
                    // next cycle, so a program never reads half of one package and half of
                    // the next within a cycle (as on a controller).
                    let package =
                        input.slots.iter().zip(&input.names).zip(values).map(|((s, n), v)| (*s, n.clone(), v));
                    lock(sh).pending_inputs.push(Pending(package.collect()));
                    None
                }
                Err(e) => {
                    let m = format!("RTDE data package for input recipe {} refused: {e}", d.recipe_id);
                    tracing::warn!(client = id, "{m}");
                    Some(text(m, TextMessage::WARNING))
                }
            }
        }
    }
}
