//! The emulator with its interpreter, on free ports, in real time.

use super::motion::Trapezoid;
use super::*;
use crate::robot::kinematics::{Box3, Pose, Q_REF};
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

/// A tiny deterministic generator for the property tests (xorshift64*).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

/// A world without its real-time loop: stepped here, tick by tick.
fn world(rate_hz: u32) -> (World, EmulatorConfig) {
    // No protective stops: these tests are about the motion alone.
    let cfg = EmulatorConfig {
        rate_hz,
        task_box: Box3 { low: [-10.0; 3], high: [10.0; 3] },
        joint_margin: 10.0,
        ..EmulatorConfig::default()
    };
    (World::new(&cfg), cfg)
}

/// Steps until the motion in force is done (at most `max_s` of controller time); returns
/// each tick's joints and TCP position.
fn run_motion(w: &mut World, cfg: &EmulatorConfig, max_s: f64) -> Vec<(Joints, [f64; 3])> {
    let dt = 1.0 / f64::from(cfg.rate_hz);
    let mut out = vec![(w.q, kinematics::forward_pose_tcp(&w.q, &w.tcp)[..3].try_into().expect("3"))];
    for _ in 0..(max_s / dt) as usize {
        step(w, cfg, dt);
        let p = kinematics::forward_pose_tcp(&w.q, &w.tcp);
        out.push((w.q, [p[0], p[1], p[2]]));
        if w.motion_done {
            assert_eq!(w.stats.protective_stops, 0, "{:?} at {:?}", w.log, w.q);
            return out;
        }
    }
    panic!("the motion did not end in {max_s} s");
}

/// Largest speed and acceleration (per element of `x`, or of its norm) over ticks `dt` apart.
fn peaks<const N: usize>(xs: &[[f64; N]], dt: f64, norm: bool) -> (f64, f64) {
    let v: Vec<[f64; N]> = xs.windows(2).map(|w| std::array::from_fn(|i| (w[1][i] - w[0][i]) / dt)).collect();
    let size = |d: &[f64; N]| {
        if norm { d.iter().map(|x| x * x).sum::<f64>().sqrt() } else { d.iter().fold(0.0f64, |m, x| m.max(x.abs())) }
    };
    let vmax = v.iter().map(size).fold(0.0, f64::max);
    let amax = v.windows(2).map(|w| size(&std::array::from_fn(|i| (w[1][i] - w[0][i]) / dt))).fold(0.0, f64::max);
    (vmax, amax)
}

#[test]
fn random_moves_never_exceed_their_joint_or_tool_limits_at_both_rates() {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    for rate in [125, 500] {
        let (mut w, cfg) = world(rate);
        let dt = 1.0 / f64::from(rate);
        w.tcp = [0.0, 0.0, 0.12, 0.0, 0.0, 0.3];
        let mut linear = 0;
        for k in 0..60 {
            let (v, a) = (rng.uniform(0.05, 1.2), rng.uniform(0.1, 3.0));
            if k % 2 == 0 {
                let goal: Joints = std::array::from_fn(|j| {
                    let step = rng.uniform(-0.6, 0.6) * if j == 1 || j == 2 { 0.3 } else { 1.0 };
                    (w.q[j] + step).clamp(-3.0, 3.0)
                });
                w.command(Motion::MoveJ { q: goal, acc: a, vel: v, t: 0.0 }, dt);
                let ticks = run_motion(&mut w, &cfg, 60.0);
                let qs: Vec<Joints> = ticks.iter().map(|t| t.0).collect();
                let (vp, ap) = peaks(&qs, dt, false);
                assert!(vp <= v * (1.0 + 1e-9) && ap <= a * (1.0 + 1e-6), "{rate} Hz movej: {vp} > {v} or {ap} > {a}");
                assert_eq!(w.q, goal, "movej arrives exactly");
            } else {
                let (v, a) = (v * 0.2, a * 0.2);
                let from = kinematics::forward_pose_tcp(&w.q, &w.tcp);
                let goal: Pose =
                    std::array::from_fn(|i| from[i] + rng.uniform(-0.08, 0.08) * if i < 3 { 1.0 } else { 0.5 });
                if super::super::urscript::builtins::line_in_reach(&w.q, &w.tcp, &goal).is_err() {
                    continue;
                }
                w.command(Motion::MoveL { pose: goal, acc: a, vel: v, t: 0.0 }, dt);
                let ticks = run_motion(&mut w, &cfg, 60.0);
                if w.motion_error.is_some() {
                    continue; // a line too near a singularity: refused, checked elsewhere
                }
                linear += 1;
                let ps: Vec<[f64; 3]> = ticks.iter().map(|t| t.1).collect();
                let (vp, ap) = peaks(&ps, dt, true);
                let lin =
                    ((goal[0] - from[0]).powi(2) + (goal[1] - from[1]).powi(2) + (goal[2] - from[2]).powi(2)).sqrt();
                let rot = kinematics::pose_error(&from, &goal).fixed_rows::<3>(3).norm();
                // The line's own limits hold when it sets the pace (the rotation follows it).
                if Trapezoid::new(lin, v, a, 0.0).total() >= Trapezoid::new(rot, v, a, 0.0).total() {
                    assert!(
                        vp <= v * (1.0 + 1e-6) + 1e-9 && ap <= a * (1.0 + 1e-3) + 1e-6,
                        "{rate} Hz movel: {vp} > {v} or {ap} > {a}"
                    );
                }
                let end = kinematics::forward_pose_tcp(&w.q, &w.tcp);
                assert!(kinematics::pose_error(&end, &goal).norm() < 1e-9, "movel arrives: {end:?} vs {goal:?}");
                // Every tick on the segment.
                let d: [f64; 3] = std::array::from_fn(|i| goal[i] - from[i]);
                for p in &ps {
                    let r: [f64; 3] = std::array::from_fn(|i| p[i] - from[i]);
                    let along = (r[0] * d[0] + r[1] * d[1] + r[2] * d[2]) / lin;
                    let off = ((r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) - along * along).max(0.0).sqrt();
                    assert!(off < 1e-8, "{rate} Hz movel: {off} m off the line");
                }
            }
        }
        assert!(linear >= 15, "only {linear} linear moves checked at {rate} Hz");
    }
}

#[test]
fn speedl_and_stopl_keep_the_tool_on_its_line_and_short_speed_commands_accumulate() {
    for rate in [125, 500] {
        let (mut w, cfg) = world(rate);
        let dt = 1.0 / f64::from(rate);
        let from = kinematics::forward_pose_tcp(&w.q, &w.tcp);
        // A jog: speedl with t = 0.01 s sent again as each one returns (2 ticks at 125 Hz,
        // 5 at 500 Hz): the tool reaches 0.2 m/s at 1 m/s² and never slows in between.
        let xd = [0.12, -0.16, 0.0, 0.0, 0.0, 0.0];
        let mut ps = vec![];
        let n = super::super::urscript::builtins::cycles(0.01, dt);
        for _ in 0..(0.5 / (n as f64 * dt)) as usize {
            w.command(Motion::SpeedL { xd, acc: 1.0, acc_rot: 1.0, t: n as f64 * dt }, dt);
            for _ in 0..n {
                step(&mut w, &cfg, dt);
                let p = kinematics::forward_pose_tcp(&w.q, &w.tcp);
                ps.push([p[0], p[1], p[2]]);
            }
        }
        let speed = kinematics::tcp_speed_tcp(&w.q, &w.qd, &w.tcp);
        let s = (speed[0].powi(2) + speed[1].powi(2) + speed[2].powi(2)).sqrt();
        assert!((s - 0.2).abs() < 1e-6, "{rate} Hz: jogged at {s} m/s, not 0.2");
        w.command(Motion::StopL { acc: 0.5, acc_rot: 0.5 }, dt);
        let mut ticks = 0;
        while !w.motion_done {
            step(&mut w, &cfg, dt);
            let p = kinematics::forward_pose_tcp(&w.q, &w.tcp);
            ps.push([p[0], p[1], p[2]]);
            ticks += 1;
            assert!(ticks < 10_000);
        }
        let took = f64::from(ticks) * dt;
        assert!((took - 0.4).abs() <= 1.5 * dt, "{rate} Hz: stopl(0.5) from 0.2 m/s took {took} s");
        let (vp, ap) = peaks(&ps, dt, true);
        assert!(vp <= 0.2 + 1e-9 && ap <= 1.0 + 1e-6, "{rate} Hz: {vp} m/s, {ap} m/s²");
        for p in &ps {
            let r = [p[0] - from[0], p[1] - from[1], p[2] - from[2]];
            let cross = (r[0] * xd[1] - r[1] * xd[0]).abs() / 0.2 + r[2].abs();
            assert!(cross < 1e-9, "{rate} Hz: the tool left its line by {cross} m");
        }
        let end = kinematics::forward_pose_tcp(&w.q, &w.tcp);
        assert!(kinematics::pose_error(&from, &end).fixed_rows::<3>(3).norm() < 1e-9, "orientation kept");
    }
}
