//! The dashboard server (port 29999): the controller's line commands and their reply
//! strings, as clients that parse the replies (ur_rtde's `DashboardClient`) expect them.
//! Commands that PolyScope added in 5.x answer as a CB3 does when emulating one.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::sync::Arc;

use super::config::Series;
use super::state::{ROBOT_IDLE, ROBOT_POWER_OFF, ROBOT_RUNNING, Request, RunState, Shared, World, lock};
use crate::robot::client::{SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP};
use crate::robot::urscript;

/// The serial number the emulated arm reports.
const SERIAL: &str = "20255500001";

fn safety_name(mode: i32) -> &'static str {
    match mode {
        SAFETY_NORMAL => "NORMAL",
        2 => "REDUCED",
        SAFETY_PROTECTIVE_STOP => "PROTECTIVE_STOP",
        4 => "RECOVERY",
        5 => "SAFEGUARD_STOP",
        6 => "SYSTEM_EMERGENCY_STOP",
        7 => "ROBOT_EMERGENCY_STOP",
        8 => "VIOLATION",
        _ => "FAULT",
    }
}

fn robot_mode_name(mode: i32) -> &'static str {
    match mode {
        ROBOT_POWER_OFF => "POWER_OFF",
        4 => "POWER_ON",
        ROBOT_IDLE => "IDLE",
        ROBOT_RUNNING => "RUNNING",
        _ => "DISCONNECTED",
    }
}

fn state_name(w: &World) -> String {
    let state = match w.run_state {
        RunState::Playing => "PLAYING",
        RunState::Paused => "PAUSED",
        RunState::Stopped => "STOPPED",
    };
    let name = w.loaded.as_ref().map(|(n, _)| n.clone()).or_else(|| w.program_name.clone());
    format!("{state} {}", name.unwrap_or_else(|| "<unnamed>".into()))
}

/// A command's reply, and what it does to the emulator (`None`: close the connection
/// after `Disconnected`).
type Handler = fn(&Shared, &mut World) -> Option<String>;

/// The commands a controller understands as a whole line (lower case), with the
/// controllers that have them; those that take an argument are [`with_argument`].
const COMMANDS: &[(&str, Series, Handler)] = &[
    ("polyscopeversion", Series::Both, |sh, _| {
        let (major, minor, bugfix, build) = sh.cfg.version();
        Some(format!("URSoftware {major}.{minor}.{bugfix}.{build} (Nov 02 2023)"))
    }),
    ("version", Series::ESeries, |sh, _| {
        let (major, minor, bugfix, build) = sh.cfg.version();
        Some(format!("Version {major}.{minor}.{bugfix}.{build}"))
    }),
    ("is in remote control", Series::ESeries, |_, _| Some("true".into())),
    // Since 3.12 on a CB3, 5.6 on an e-Series.
    ("get serial number", Series::Both, |_, _| Some(SERIAL.into())),
    ("get robot model", Series::Both, |_, _| Some("UR5".into())),
    ("power on", Series::Both, power_on),
    ("power off", Series::Both, power_off),
    ("brake release", Series::Both, brake_release),
    ("play", Series::Both, play),
    ("pause", Series::Both, pause),
    ("stop", Series::Both, stop),
    ("running", Series::Both, |_, w| Some(format!("Program running: {}", w.run_state == RunState::Playing))),
    ("programstate", Series::Both, |_, w| Some(state_name(w))),
    ("get loaded program", Series::Both, |_, w| {
        Some(match &w.loaded {
            Some((name, _)) => format!("Loaded program: {name}"),
            None => "No program loaded".into(),
        })
    }),
    ("isprogramsaved", Series::Both, |_, w| {
        Some(format!("true {}", w.loaded.as_ref().map_or("<unnamed>", |(n, _)| n.as_str())))
    }),
    ("unlock protective stop", Series::Both, unlock_protective_stop),
    ("safetymode", Series::Both, |_, w| Some(format!("Safetymode: {}", safety_name(w.safety_mode)))),
    ("safetystatus", Series::Both, |_, w| Some(format!("Safetystatus: {}", safety_name(w.safety_mode)))),
    ("robotmode", Series::Both, |_, w| Some(format!("Robotmode: {}", robot_mode_name(w.robot_mode)))),
    ("close safety popup", Series::Both, |_, _| Some("closing safety popup".into())),
    ("close popup", Series::Both, |_, _| Some("closing popup".into())),
    ("restart safety", Series::Both, restart_safety),
    ("shutdown", Series::Both, |_, _| Some("Shutting down".into())),
    // e-Series only (a CB3 does not understand it).
    ("clear operational mode", Series::ESeries, |_, _| {
        Some("No longer controlling the operational mode. Current operational mode: 'AUTOMATIC'.".into())
    }),
    // Since 3.13 on a CB3, 5.8 on an e-Series.
    ("savelog", Series::Both, |_, _| Some("Log saved to disk".into())),
    ("get operational mode", Series::ESeries, |_, _| Some("NONE".into())),
    ("emulator stats", Series::Both, |_, w| Some(serde_json::to_string(&w.stats).unwrap_or_default())),
    ("quit", Series::Both, |_, _| None),
];

/// The reply to one command line (`None`: close the connection after `Disconnected`).
fn reply(sh: &Shared, line: &str) -> Option<String> {
    let raw = line.trim();
    let cmd = raw.to_lowercase();
    let mut w = lock(sh);
    match COMMANDS.iter().find(|(name, series, _)| *name == cmd && series.on(&sh.cfg)) {
        Some((_, _, handler)) => handler(sh, &mut w),
        None => Some(with_argument(sh, &mut w, raw, &cmd)),
    }
}

/// The reply to a command with an argument (`load NAME`, `popup TEXT`, …), or that it is
/// not understood.
fn with_argument(sh: &Shared, w: &mut World, raw: &str, cmd: &str) -> String {
    if let Some(rest) = cmd.strip_prefix("load ") {
        let name = raw[raw.len() - rest.len()..].trim().to_owned();
        load(sh, w, &name)
    } else if cmd.starts_with("popup ") {
        w.log_line(format!("popup: {}", &raw[6..]));
        "showing popup".into()
    } else if cmd.starts_with("addtolog ") {
        w.log_line(format!("log: {}", &raw[9..]));
        "Added log message".into()
    } else if cmd.starts_with("setuserrole ") && !sh.cfg.e_series() {
        format!("Setting user role: {}", &raw[12..])
    } else {
        format!("could not understand: '{raw}'")
    }
}

fn power_on(_: &Shared, w: &mut World) -> Option<String> {
    if w.robot_mode == ROBOT_POWER_OFF {
        w.robot_mode = ROBOT_IDLE;
        w.log_line("robot powered on".into());
    }
    Some("Powering on".into())
}

fn power_off(_: &Shared, w: &mut World) -> Option<String> {
    w.robot_mode = ROBOT_POWER_OFF;
    w.requests.push(Request::Stop("power off"));
    w.run_state = RunState::Stopped;
    Some("Powering off".into())
}

fn brake_release(_: &Shared, w: &mut World) -> Option<String> {
    if w.robot_mode != ROBOT_POWER_OFF {
        w.robot_mode = ROBOT_RUNNING;
    }
    Some("Brake releasing".into())
}

/// `play`: resumes a paused program, or starts the loaded one.
fn play(_: &Shared, w: &mut World) -> Option<String> {
    Some(match (w.run_state, w.loaded.clone()) {
        _ if w.robot_mode != ROBOT_RUNNING || w.safety_mode != SAFETY_NORMAL => "Failed to execute: play".into(),
        (RunState::Paused, _) => {
            w.requests.push(Request::Resume);
            "Starting program".into()
        }
        (_, Some((name, text))) => match urscript::parse(&text) {
            Ok(p) => {
                w.requests.push(Request::Start {
                    program: p,
                    source: format!("the dashboard ({name})"),
                    secondary: false,
                });
                "Starting program".into()
            }
            Err(e) => {
                w.log_line(format!("program {name} not started: syntax error at {e}"));
                "Failed to execute: play".into()
            }
        },
        _ => "Failed to execute: play".into(),
    })
}

fn pause(_: &Shared, w: &mut World) -> Option<String> {
    Some(if w.run_state == RunState::Playing {
        w.requests.push(Request::Pause);
        "Pausing program".into()
    } else {
        "Failed to execute: pause".into()
    })
}

fn stop(_: &Shared, w: &mut World) -> Option<String> {
    Some(if w.run_state == RunState::Stopped {
        "Failed to execute: stop".into()
    } else {
        w.requests.push(Request::Stop("stopped from the dashboard"));
        "Stopped".into()
    })
}

/// `unlock protective stop`: refused until `unlock_delay` after the stop.
fn unlock_protective_stop(sh: &Shared, w: &mut World) -> Option<String> {
    Some(match w.pstop_at {
        Some(at) if at.elapsed() < sh.cfg.unlock_delay => format!(
            "Cannot unlock protective stop until {}s after occurrence. Always inspect cause of protective stop \
             before unlocking",
            sh.cfg.unlock_delay.as_secs_f64()
        ),
        _ => {
            w.safety_mode = SAFETY_NORMAL;
            w.pstop_at = None;
            "Protective stop releasing".into()
        }
    })
}

fn restart_safety(_: &Shared, w: &mut World) -> Option<String> {
    w.safety_mode = SAFETY_NORMAL;
    w.pstop_at = None;
    w.robot_mode = ROBOT_POWER_OFF;
    Some("Restarting safety".into())
}

/// `load NAME`: a URScript program from the programs folder.
fn load(sh: &Shared, w: &mut World, name: &str) -> String {
    let Some(dir) = &sh.cfg.programs_dir else { return format!("File not found: {name}") };
    // Only names inside the folder.
    let rel = name.trim_start_matches("/programs/").trim_start_matches('/');
    if rel.split('/').any(|c| c == "..") {
        return format!("File not found: {name}");
    }
    match std::fs::read_to_string(dir.join(rel)) {
        Ok(text) => {
            w.loaded = Some((name.to_owned(), text));
            w.program_name = None;
            format!("Loading program: {name}")
        }
        Err(_) => format!("File not found: {name}"),
    }
}

/// Longest command line read (bytes); a longer one is not understood, and its rest skipped.
const MAX_LINE: u64 = 4096;

pub(super) fn session(sh: &Arc<Shared>, s: TcpStream, _id: usize) {
    let Ok(mut out) = s.try_clone() else { return };
    if out.write_all(b"Connected: Universal Robots Dashboard Server\n").is_err() {
        return;
    }
    let mut reader = BufReader::new(s);
    let mut buf = Vec::new();
    loop {
        buf.clear();
        // A bounded read: a client that never sends a newline cannot grow this buffer.
        match (&mut reader).take(MAX_LINE).read_until(b'\n', &mut buf) {
            Ok(0) | Err(_) => return,
            Ok(_) => {}
        }
        let r = if buf.ends_with(b"\n") {
            let line = String::from_utf8_lossy(&buf);
            let Some(r) = reply(sh, line.trim_end_matches(['\n', '\r'])) else {
                let _ = out.write_all(b"Disconnected\n");
                return;
            };
            r
        } else {
            // Over MAX_LINE: skip to the end of that line.
            let mut rest = Vec::new();
            loop {
                rest.clear();
                match (&mut reader).take(MAX_LINE).read_until(b'\n', &mut rest) {
                    Ok(0) | Err(_) => return,
                    Ok(_) if rest.ends_with(b"\n") => break,
                    Ok(_) => {}
                }
            }
            format!("could not understand: a command line longer than {MAX_LINE} bytes")
        };
        if out.write_all(format!("{r}\n").as_bytes()).is_err() {
            return;
        }
    }
}
