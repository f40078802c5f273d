//! The connected arm: the RTDE session and the control program on the controller,
//! commands and the newest state with their faults, and the reset motion polled once per
//! robot cycle.

use std::time::{Duration, Instant};

use super::config::{RobotConfig, RobotError};
use crate::robot::client::{self, ClientError, Command, Endpoint, RobotState, RtdeClient};
use crate::robot::kinematics::Q_REF;
use crate::robot::script::{Mode, ScriptParams};

/// The connected robot: RTDE session plus what is needed to recover it.
pub(super) struct Robot {
    pub(super) cfg: RobotConfig,
    pub(super) ep: Endpoint,
    pub(super) script: ScriptParams,
    pub(super) rtde: RtdeClient,
    pub(super) move_id: i32,
    /// Whether dropping this session sends the exit stop.
    pub(super) armed: bool,
}

/// Why a robot cycle could not go on.
#[derive(Debug)]
pub(super) enum Fault {
    /// The controller is in a protective stop.
    ProtectiveStop,
    /// The connection is gone (why).
    Lost(String),
}

impl Robot {
    pub(super) fn connect(cfg: &RobotConfig) -> Result<Robot, RobotError> {
        let ep = cfg.endpoint();
        let script = cfg.script();
        let err = |source| RobotError::Robot { host: cfg.host.clone(), source };
        let rtde = RtdeClient::connect(&ep, cfg.rtde_frequency_hz, &script).map_err(err)?;
        let (ma, mi, bf, bu) = rtde.controller_version;
        tracing::info!(host = %cfg.host, "RTDE connected to controller {ma}.{mi}.{bf}.{bu}");
        let mut r = Robot { cfg: cfg.clone(), ep, script, rtde, move_id: 0, armed: true };
        r.start_program()?;
        Ok(r)
    }

    pub(super) fn err(&self, source: ClientError) -> RobotError {
        RobotError::Robot { host: self.cfg.host.clone(), source }
    }

    /// Uploads the control program and waits until it echoes the heartbeat.
    pub(super) fn start_program(&mut self) -> Result<(), RobotError> {
        // A stop command first, so the program's first read is a safe one.
        self.send(&Command::stop())?;
        client::send_script(&self.ep, &self.script.program()).map_err(|e| self.err(e))?;
        let wait = Duration::from_secs(3);
        let start = Instant::now();
        loop {
            let seq = self.send(&Command::stop())?;
            std::thread::sleep(Duration::from_millis(10));
            let s = self.rtde.latest().map_err(|e| self.err(e))?;
            if s.is_some_and(|s| s.runtime_state == client::RUNTIME_PLAYING && s.echo_seq == seq) {
                self.move_id = s.map_or(0, |s| s.done_move);
                return Ok(());
            }
            if start.elapsed() > wait {
                return Err(RobotError::ProgramNotRunning(wait));
            }
        }
    }

    pub(super) fn send(&mut self, c: &Command) -> Result<i32, RobotError> {
        self.rtde.send(c).map_err(|e| RobotError::Robot { host: self.cfg.host.clone(), source: e })
    }

    /// The newest state, or the fault that makes it unusable.
    pub(super) fn state(&self) -> Result<RobotState, Fault> {
        match self.rtde.latest() {
            Err(e) => Err(Fault::Lost(e.to_string())),
            Ok(None) => Err(Fault::Lost("no robot state yet".into())),
            Ok(Some(s)) if s.received.elapsed().as_secs_f64() > self.cfg.state_timeout_s => {
                Err(Fault::Lost(format!("no robot state for {:.2} s", s.received.elapsed().as_secs_f64())))
            }
            Ok(Some(s)) if s.safety_mode == client::SAFETY_PROTECTIVE_STOP => Err(Fault::ProtectiveStop),
            Ok(Some(s)) => Ok(s),
        }
    }

    /// Sends a command; a failed write is a lost connection.
    pub(super) fn command(&mut self, c: &Command) -> Result<(), Fault> {
        self.rtde.send(c).map(|_| ()).map_err(|e| Fault::Lost(e.to_string()))
    }

    /// Best-effort stop on the way out: stop in the registers, then replace the program
    /// by a bare `stopj`.
    pub(super) fn stop_now(&mut self) {
        for _ in 0..3 {
            let _ = self.rtde.send(&Command::stop());
        }
        let _ = client::send_script(&self.ep, &crate::robot::script::stop_program(self.cfg.stop_acc));
    }
}

impl Drop for Robot {
    fn drop(&mut self) {
        if self.armed {
            self.stop_now();
        }
    }
}

/// The reset motion as a state machine polled once per robot cycle, so that weights can
/// be received while the arm moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Reset {
    /// Braking to rest.
    Braking { since: Instant },
    /// `movej` to q_ref under this move id.
    Moving { id: i32, since: Instant },
    /// At q_ref and stopped.
    Done,
}

impl Reset {
    pub(super) fn begin() -> Reset {
        Reset::Braking { since: Instant::now() }
    }

    /// The command for this cycle; advances on the state.
    pub(super) fn poll(&mut self, s: &RobotState, robot: &mut Robot) -> Command {
        let still = s.qd.iter().all(|v| v.abs() < 1e-3);
        match *self {
            Reset::Braking { since } => {
                if still || since.elapsed() > Duration::from_secs(2) {
                    robot.move_id = robot.move_id.wrapping_add(1);
                    *self = Reset::Moving { id: robot.move_id, since: Instant::now() };
                    return self.poll(s, robot);
                }
                Command::stop()
            }
            Reset::Moving { id, since } => {
                if s.done_move == id {
                    *self = Reset::Done;
                    return Command::stop();
                }
                if since.elapsed() > Duration::from_secs_f64(robot.cfg.reset_s + 5.0) {
                    // The move was lost (program restarted): ask again under a new id.
                    *self = Reset::begin();
                }
                Command { mode: Mode::Move, joints: Q_REF, acc: 0.0, move_id: id, move_s: robot.cfg.reset_s }
            }
            Reset::Done => Command::stop(),
        }
    }
}
