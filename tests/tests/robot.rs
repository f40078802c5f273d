//! Robot actor against the UR5 emulator: the real `learner`, `actor robot` and
//! `ur5-emulator` binaries over real iceoryx2 and real TCP on 127.0.0.1; and the emulator
//! against a real UR client, SDU Robotics' ur_rtde from PyPI, in a private network
//! namespace per test (ur_rtde 1.6.5 connects to the controller's fixed ports).

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dtppo_tests::{Csv, Guard, Scratch, run_bounded, wait_exit};

use crate::{ACTOR, learner_run};

/// The emulator binary under test.
const EMULATOR: &str = env!("CARGO_BIN_EXE_dtppo-ur5-emulator");
/// Safety limit on every wait (keeps a hung child from hanging the suite; not a timing check).
const LIMIT: Duration = Duration::from_secs(300);
/// A tight box around the reset pose (its end-effector is at y = -0.019, z = 0.770), so
/// that random actions reach its walls within a few episodes.
const TIGHT_LOW: &str = "-0.2,-10,0.74";
const TIGHT_HIGH: &str = "0.2,0.02,10";

/// A running emulator and its ports.
struct Emulator {
    /// Kills the emulator when dropped.
    _guard: Guard,
    ports: [u16; 3],
}

fn port_of(line: &str, key: &str) -> u16 {
    let field =
        line.split_whitespace().find_map(|f| f.strip_prefix(key)).unwrap_or_else(|| panic!("{key} in {line:?}"));
    field.rsplit(':').next().and_then(|p| p.parse().ok()).unwrap_or_else(|| panic!("port in {field:?}"))
}

impl Emulator {
    /// Starts an emulator on `ports` (0 = any free port) with extra flags.
    fn start(ports: [u16; 3], extra: &[&str], log: &Path) -> Emulator {
        let err = std::fs::File::create(log).expect("emulator log should be creatable");
        let mut child = Command::new(EMULATOR)
            .args(["--host", "127.0.0.1"])
            .args(["--rtde-port", &ports[0].to_string(), "--script-port", &ports[1].to_string()])
            .args(["--dashboard-port", &ports[2].to_string()])
            // The ports the actor does not use: any free ones, never the controller's own.
            .args(["--primary-port", "0", "--realtime-port", "0"])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(err)
            .spawn()
            .expect("emulator should start");
        let out = child.stdout.take().expect("piped stdout");
        let guard = Guard(child);
        // The first line names the bound ports (EOF if it failed to start).
        let mut line = String::new();
        BufReader::new(out).read_line(&mut line).expect("emulator stdout should be readable");
        assert!(line.starts_with("ur5-emulator "), "emulator did not start: {line:?}; see {}", log.display());
        let ports = [port_of(&line, "rtde="), port_of(&line, "script="), port_of(&line, "dashboard=")];
        Emulator { _guard: guard, ports }
    }

    /// The emulator's counters, from its dashboard.
    fn stats(&self) -> serde_json::Value {
        let s = TcpStream::connect(("127.0.0.1", self.ports[2])).expect("dashboard should accept");
        s.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
        let mut w = s.try_clone().expect("clone");
        let mut r = BufReader::new(s);
        let mut greeting = String::new();
        r.read_line(&mut greeting).expect("greeting");
        w.write_all(b"emulator stats\n").expect("command");
        let mut line = String::new();
        r.read_line(&mut line).expect("stats reply");
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("stats JSON {line:?}: {e}"))
    }

    fn stat(&self, key: &str) -> f64 {
        self.stats()[key].as_f64().unwrap_or_else(|| panic!("stat {key}"))
    }
}

/// A learner for UR-Reacher-2 that waits for a separately started actor: b = 100 at
/// δt = 40 ms, 1 s episodes, `updates` updates.
fn robot_learner(s: &Scratch, updates: usize) -> Command {
    let steps = (updates * 100 * 4).to_string();
    let mut c = learner_run(
        s,
        &[
            "--task",
            "ur-reacher-2",
            "--actors",
            "1",
            "--no-actors",
            "--batch-size",
            "100",
            "--minibatch-size",
            "50",
            "--set",
            "episode_s=1.0",
            "--total-physics-steps",
            &steps,
        ],
    );
    c.stdout(Stdio::null());
    c
}

/// `actor robot` against `emu`, logging into `log`.
fn robot_actor(s: &Scratch, emu: &Emulator, extra: &[&str], log: &Path) -> Command {
    let out = std::fs::File::create(log).expect("actor log should be creatable");
    let mut c = Command::new(ACTOR);
    c.current_dir(dtppo_tests::repo_root())
        .arg("robot")
        .arg("--run-dir")
        .arg(s.run_dir())
        .args(["--run-id", &s.run_id, "--host", "127.0.0.1"])
        .args(["--rtde-port", &emu.ports[0].to_string(), "--script-port", &emu.ports[1].to_string()])
        .args(["--dashboard-port", &emu.ports[2].to_string()])
        .args(["--reset-s", "0.5", "--learner-timeout-s", "120", "--wait-run-s", "120"])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(out.try_clone().expect("clone log"))
        .stderr(out);
    c
}

fn spawn(mut c: Command) -> Guard {
    Guard(c.spawn().expect("process should start"))
}

fn wait_for(what: &str, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(start.elapsed() < LIMIT, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The robot actor's episode records.
fn episodes(run_dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join("robot-0.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).expect("episode line should be JSON"))
        .collect()
}

fn read(p: &PathBuf) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

#[test]
fn robot_actor_joins_a_learner_and_keeps_the_arm_in_its_box() {
    let s = Scratch::new("robot-join");
    let emu = Emulator::start(
        [0; 3],
        &["--box-low", TIGHT_LOW, "--box-high", TIGHT_HIGH, "--box-margin-m", "0.05"],
        &s.runs_dir.join("emu.log"),
    );
    let mut learner = spawn(robot_learner(&s, 3));
    let log = s.runs_dir.join("actor.log");
    let mut actor =
        spawn(robot_actor(&s, &emu, &["--safety-box-low", TIGHT_LOW, "--safety-box-high", TIGHT_HIGH], &log));
    let st = wait_exit(&mut learner, Instant::now() + LIMIT, "learner did not finish");
    assert!(st.success(), "learner failed; actor log:\n{}", read(&log));
    let st = wait_exit(&mut actor, Instant::now() + LIMIT, "robot actor did not finish");
    assert!(st.success(), "robot actor failed:\n{}", read(&log));

    // The learner trained on exactly what the robot actor recorded sending: three shares of
    // 100 that continue without gaps, every transition as written (digests), nothing stale.
    let dir = s.run_dir();
    let a = dtppo_tests::audit_run(&dir, 1, 100);
    assert!(a.clean(), "{:#?}", a.problems);
    assert_eq!((a.updates, a.matched_shares, a.transitions), (3, 3, 300), "{a:?}");
    assert_eq!((a.incarnations, a.stopped), (1, 1), "one robot actor process, stopped by the learner: {a:?}");
    assert!(Csv::read(&dir.join("metrics.csv")).col("rejected_samples").iter().all(|&r| r == 0.0));

    // Whole episodes of 25 agent steps, paced at δt = 40 ms, with the safety layer at work.
    let eps = episodes(&dir);
    assert!(eps.len() >= 12, "{} episodes", eps.len());
    for e in &eps {
        assert_eq!(e["end"], "time-limit", "{e}");
        assert_eq!(e["steps"], 25, "{e}");
        let p50 = e["cycle"]["p50_ms"].as_f64().expect("p50");
        assert!((30.0..50.0).contains(&p50), "agent cycle p50 {p50} ms should be δt = 40 ms");
        assert!(e["obs_age"]["max_ms"].as_f64().is_some());
    }
    let corrections: f64 = eps.iter().map(|e| e["corrections"].as_f64().expect("corrections")).sum();
    assert!(corrections > 0.0, "the tight box should have needed the safety correction");
    // The emulator's own record: never outside the box by more than latency's worth, and
    // no protective stop.
    assert_eq!(emu.stat("protective_stops"), 0.0);
    let excursion = emu.stat("max_box_excursion_m");
    assert!(excursion < 0.02, "the arm left the safety box by {excursion} m");
}

#[test]
fn killing_the_robot_actor_stops_the_arm_by_the_watchdog() {
    let s = Scratch::new("robot-kill");
    // An e-Series rate here (the other tests run the CB3's 125 Hz).
    let emu = Emulator::start([0; 3], &["--rate-hz", "500"], &s.runs_dir.join("emu.log"));
    let _learner = spawn(robot_learner(&s, 1000));
    let log = s.runs_dir.join("actor.log");
    let mut actor = spawn(robot_actor(&s, &emu, &["--rtde-frequency-hz", "500"], &log));
    // Kill it while the arm follows speedj fast.
    wait_for("the arm to move under speedj", || emu.stat("speed_ticks") > 50.0 && emu.stat("speed") > 0.1);
    actor.0.kill().expect("SIGKILL");
    let _ = actor.0.wait();
    wait_for("the arm to come to rest", || emu.stat("watchdog_stops") >= 1.0 && emu.stat("still_s") > 0.2);
    assert_eq!(emu.stat("speed"), 0.0);
    // Heartbeat stale for the 0.2 s watchdog, then braking from ≤ 1 rad/s at 2 rad/s²
    // (0.5 s), in the emulator's controller time.
    let t = emu.stat("watchdog_stop_s");
    assert!(t > 0.2 && t <= 0.2 + 0.5 + 0.05, "arm at rest {t} s after the last command");
    assert_eq!(emu.stat("protective_stops"), 0.0);
}

#[test]
fn restarting_the_emulator_mid_run_is_survived() {
    let s = Scratch::new("robot-restart");
    let emu_log = s.runs_dir.join("emu.log");
    let emu = Emulator::start([0; 3], &[], &emu_log);
    let ports = emu.ports;
    let mut learner = spawn(robot_learner(&s, 4));
    let log = s.runs_dir.join("actor.log");
    let mut actor = spawn(robot_actor(&s, &emu, &["--reconnect-s", "30"], &log));
    wait_for("two episodes", || episodes(&s.run_dir()).len() >= 2);
    drop(emu); // SIGKILL: every socket of the controller goes away at once
    std::thread::sleep(Duration::from_millis(300));
    let emu = Emulator::start(ports, &[], &s.runs_dir.join("emu2.log"));
    let st = wait_exit(&mut learner, Instant::now() + LIMIT, "learner did not finish");
    assert!(st.success(), "learner failed; actor log:\n{}", read(&log));
    let st = wait_exit(&mut actor, Instant::now() + LIMIT, "robot actor did not finish");
    assert!(st.success(), "robot actor failed:\n{}", read(&log));
    let text = read(&log);
    assert!(text.contains("connection lost") && text.contains("reconnected"), "{text}");
    assert!(emu.stat("programs_started") >= 1.0, "the program was uploaded again");
    // Across the reconnect the learner trained on exactly what the actor recorded sending.
    let a = dtppo_tests::audit_run(&s.run_dir(), 1, 100);
    assert!(a.clean(), "{:#?}", a.problems);
    assert_eq!((a.updates, a.matched_shares, a.transitions), (4, 4, 400), "{a:?}");
}

#[test]
fn too_many_protective_stops_end_the_run_with_a_message() {
    let s = Scratch::new("robot-pstop");
    // The controller's box is tighter than the actor's, so the controller stops the arm.
    let emu = Emulator::start(
        [0; 3],
        &["--box-low", TIGHT_LOW, "--box-high", TIGHT_HIGH, "--box-margin-m", "0", "--unlock-delay-s", "0.2"],
        &s.runs_dir.join("emu.log"),
    );
    let _learner = spawn(robot_learner(&s, 1000));
    let log = s.runs_dir.join("actor.log");
    let mut actor = spawn(robot_actor(&s, &emu, &["--max-pstops", "1", "--pstop-unlock-wait-s", "0.3"], &log));
    let st = wait_exit(&mut actor, Instant::now() + LIMIT, "robot actor did not finish");
    let text = read(&log);
    assert!(!st.success(), "the run should end: {text}");
    assert!(text.contains("2 protective stops within 600 s (limit 1)"), "{text}");
    assert!(text.contains("protective stop unlocked"), "the first stop was unlocked: {text}");
    assert!(emu.stat("protective_stops") >= 2.0);
}

#[test]
fn a_robot_actor_is_refused_by_a_learner_of_another_task() {
    let s = Scratch::new("robot-mismatch");
    let mut c = learner_run(&s, &["--task", "reacher", "--actors", "1", "--no-actors"]);
    c.stdout(Stdio::null()).stderr(Stdio::null());
    let _learner = spawn(c);
    let mut a = Command::new(ACTOR);
    a.current_dir(dtppo_tests::repo_root()).arg("robot").arg("--run-dir").arg(s.run_dir()).args([
        "--host",
        "127.0.0.1",
        "--rtde-port",
        "1",
        "--wait-run-s",
        "120",
    ]);
    let out = run_bounded(a, LIMIT);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("trains task `reacher` (obs 9, act 2") && err.contains("`ur-reacher-2` (obs 8, act 2"),
        "{err}"
    );
}

// ---------------------------------------------------------------- ur_rtde acceptance

/// The ur_rtde release the acceptance tests use.
const UR_RTDE: &str = "ur-rtde==1.6.5";

/// The Python of a virtual environment with ur_rtde, made on first use under `target/`
/// (CI included). Panics with what to install when it cannot be made: these tests never
/// skip.
fn ur_rtde_python() -> PathBuf {
    dtppo_tests::python_venv(
        "ur-rtde-venv",
        &[UR_RTDE],
        "import importlib.metadata as m, rtde_receive, rtde_control, rtde_io, dashboard_client; \
         assert m.version('ur-rtde') == '1.6.5'",
    )
}

/// Runs case `case` of `tests/ur_rtde/check.py` against a fresh emulator at `rate_hz`, in
/// a network namespace of its own (loopback only), and returns its last line.
fn ur_rtde_case(case: &str, rate_hz: u32) -> String {
    let py = ur_rtde_python();
    let script = dtppo_tests::repo_root().join("tests").join("ur_rtde").join("check.py");
    let mut c = Command::new("unshare");
    c.args(["--net", "--", "sh", "-c", "ip link set lo up && exec \"$0\" \"$@\""])
        .arg(&py)
        .arg(&script)
        .arg(EMULATOR)
        .arg(rate_hz.to_string())
        .arg(case)
        .stdin(Stdio::null());
    let start = Instant::now();
    let out = run_bounded(c, LIMIT);
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success(),
        "ur_rtde case `{case}` at {rate_hz} Hz failed ({}; a private network namespace needs `unshare --net` and \
         `ip`, i.e. root as in CI):\n{stdout}\n{stderr}",
        out.status
    );
    let last = stdout.lines().last().unwrap_or_default().to_owned();
    assert!(last.starts_with(&format!("ok {case} ")), "{stdout}\n{stderr}");
    eprintln!("ur_rtde {case} at {rate_hz} Hz: {last} (wall {:.2} s)", start.elapsed().as_secs_f64());
    last
}

/// [`ur_rtde_case`] at 125 Hz (a CB3) and 500 Hz (an e-Series).
fn ur_rtde_case_at_both_rates(case: &str) {
    for rate in [125, 500] {
        ur_rtde_case(case, rate);
    }
}

#[test]
fn ur_rtde_receive_reads_the_arm_at_both_rates() {
    ur_rtde_case_at_both_rates("receive");
}

#[test]
fn ur_rtde_io_writes_registers_the_running_program_reads() {
    ur_rtde_case_at_both_rates("io");
}

#[test]
fn ur_rtde_dashboard_client_drives_the_controller() {
    ur_rtde_case_at_both_rates("dashboard");
}

#[test]
fn ur_rtde_control_uploads_its_script_and_moves_the_arm() {
    ur_rtde_case_at_both_rates("control");
}

#[test]
fn ur_rtde_movel_speedl_jog_and_servol_keep_the_tool_on_its_line_within_its_limits() {
    ur_rtde_case_at_both_rates("linear");
}

#[test]
fn ur_rtde_inverse_kinematics_tcp_payload_and_safety_queries_answer_like_a_controller() {
    ur_rtde_case_at_both_rates("kinematics");
}

#[test]
fn programs_are_framed_whole_sec_programs_run_beside_and_incomplete_ones_are_refused() {
    ur_rtde_case_at_both_rates("delivery");
}

#[test]
fn hostile_programs_never_pause_the_rtde_stream_or_the_dashboard() {
    ur_rtde_case_at_both_rates("hostile");
}
