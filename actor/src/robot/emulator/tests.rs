//! The emulator with its interpreter, on free ports, in real time.

use super::*;
use crate::robot::script::{Mode, ScriptParams};

fn emulator(rate_hz: u32) -> Emulator {
    let cfg = EmulatorConfig {
        rtde_port: 0,
        primary_port: 0,
        script_port: 0,
        realtime_port: 0,
        dashboard_port: 0,
        rate_hz,
        ..EmulatorConfig::default()
    };
    Emulator::start(cfg).expect("emulator starts on free ports")
}

fn wait_until(e: &Emulator, what: &str, mut ok: impl FnMut(&Emulator) -> bool) {
    for _ in 0..5000 {
        if ok(e) {
            return;
        }
        e.wait_ticks(1);
    }
    panic!("timed out waiting for {what}; log: {:#?}", e.log());
}

/// The actor's program with speed mode on joint 1 at 0.4 rad/s.
fn speeding(e: &Emulator) -> ScriptParams {
    let p = ScriptParams::default();
    e.run_script(&p.program()).expect("the actor's program parses");
    e.set_input_int(24, Mode::Speed as i32);
    e.set_input_double(25, 0.4);
    e.set_input_double(30, 2.0);
    p
}

#[test]
fn the_actors_program_is_interpreted_speedj_follows_and_its_watchdog_stops_the_arm() {
    let e = emulator(500);
    speeding(&e);
    let mut beat = 0;
    wait_until(&e, "joint 1 at 0.4 rad/s", |e| {
        beat += 1;
        e.set_input_int(25, beat);
        (e.joints().1[1] - 0.4).abs() < 1e-9
    });
    assert!((beat - 1..=beat).contains(&e.output_int(24)), "the program echoes the heartbeat");
    assert!(e.stats().programs_started == 1 && e.stats().speed_ticks > 0);
    // The heartbeat stops: the program's own watchdog (0.2 s) brakes at 2 rad/s².
    wait_until(&e, "the watchdog stop", |e| e.stats().watchdog_stops == 1 && e.joints().1 == [0.0; 6]);
    let t = e.stats().watchdog_stop_s;
    // 0.2 s stale, then 0.4 rad/s at 2 rad/s² = 0.2 s of braking.
    assert!((t - 0.4).abs() < 0.02, "at rest {t} s after the last heartbeat");
    assert!(e.program_running(), "the watchdog stops the arm, not the program");
}

#[test]
fn the_actors_movej_reaches_its_goal_and_reports_the_move_id() {
    let e = emulator(125);
    let p = ScriptParams::default();
    e.run_script(&p.program()).expect("parses");
    // The program reads the finished move id when it starts: let it start first.
    wait_until(&e, "the program to start", Emulator::program_running);
    e.wait_ticks(2);
    let mut goal = Q_REF;
    goal[1] += 0.2;
    for (j, g) in goal.iter().enumerate() {
        e.set_input_double(24 + j, *g);
    }
    e.set_input_double(31, 0.3);
    e.set_input_int(26, 7);
    e.set_input_int(24, Mode::Move as i32);
    let mut beat = 0;
    wait_until(&e, "move 7 done", |e| {
        beat += 1;
        e.set_input_int(25, beat);
        e.output_int(25) == 7
    });
    assert!((e.joints().0[1] - goal[1]).abs() < 1e-9, "{:?}", e.joints().0);
    assert_eq!(e.stats().moves_done, 1);
}

#[test]
fn a_runtime_error_stops_the_program_and_the_arm_with_a_log_line() {
    let e = emulator(125);
    // A thread starts a 4 s movej of joint 5 over 2 rad; the main thread fails 0.2 s in. The
    // move must stop with the program, long before its goal.
    let mut goal = Q_REF;
    goal[5] += 2.0;
    let goal = goal.map(|x| x.to_string()).join(", ");
    e.run_script(&format!(
        "thread mover():\n  movej([{goal}], t=4.0)\nend\nrun mover()\nsleep(0.2)\nx = 1\nnot_a_builtin(x)\n"
    ))
    .expect("parses");
    wait_until(&e, "the program to end", |e| e.stats().program_errors == 1);
    wait_until(&e, "the arm at rest", |e| e.joints().1 == [0.0; 6]);
    assert!(!e.program_running());
    let moved = e.joints().0[5] - Q_REF[5];
    assert!(moved > 0.0 && moved < 0.5, "the error stopped the move after {moved} rad of 2");
    let log = e.log().join("\n");
    assert!(log.contains("line 7:1: unknown function `not_a_builtin`"), "{log}");
    // A syntax error runs nothing.
    let err = e.run_script("def f():\n  x = (1\nend\n").expect_err("syntax error");
    assert_eq!((err.line, err.col), (2, 9), "{err}");
    e.wait_ticks(5);
    assert_eq!(e.stats().programs_started, 1);
}

#[test]
fn leaving_the_safety_box_is_a_protective_stop_that_halts_the_program() {
    let e = emulator(500);
    e.run_script("speedj([0, 1.0, 0, 0, 0, 0], 2.0, 10)\n").expect("parses");
    wait_until(&e, "a protective stop", |e| e.stats().protective_stops == 1);
    assert!(!e.program_running(), "a protective stop halts the program");
    assert_eq!(e.joints().1, [0.0; 6]);
    // Refused until unlocked.
    e.run_script("speedj([0, -0.1, 0, 0, 0, 0], 2.0, 1)\n").expect("parses");
    e.wait_ticks(5);
    assert_eq!(e.stats().programs_started, 1);
    assert!(e.log().join("\n").contains("refused: the robot is in a protective stop"));
}
