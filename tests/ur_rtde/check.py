"""Acceptance checks of ur5-emulator with SDU Robotics' ur_rtde (PyPI `ur-rtde`).

Run inside a private network namespace (tests/tests/robot.rs does: `unshare -n`), because
ur_rtde 1.6.5 connects to the controller's fixed ports (RTDE 30004, URScript 30003,
dashboard 29999) and other tests and agents run beside this one. The script starts the
emulator on those standard ports on 127.0.0.1, runs one case against it, and exits with
status 0 and a last line `ok CASE {json}`, or with an AssertionError naming what differed.

usage: check.py EMULATOR_BINARY RATE_HZ CASE   (CASE: receive | io | dashboard | control)
"""

import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time

import dashboard_client
import rtde_control
import rtde_io
import rtde_receive

HOST = "127.0.0.1"
# The emulator's starting pose (actor/src/robot/kinematics.rs Q_REF).
Q_REF = [1.58724391, -2.4, 1.5, -0.71790582, 1.63685572, 1.00910473]
# UR5 DH parameters, for an independent forward kinematics of the flange.
DH_D = [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823]
DH_A = [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0]
DH_ALPHA = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def flange_pose(q):
    """Flange pose [x, y, z, rx, ry, rz] (rotation vector) for joints q."""
    t = [[float(i == j) for j in range(4)] for i in range(4)]
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        t = matmul(t, [[ct, -st * ca, st * sa, DH_A[i] * ct], [st, ct * ca, -ct * sa, DH_A[i] * st],
                       [0.0, sa, ca, DH_D[i]], [0.0, 0.0, 0.0, 1.0]])
    r = [row[:3] for row in t[:3]]
    angle = math.acos(max(-1.0, min(1.0, (r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0)))
    axis = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]]
    n = math.sqrt(sum(a * a for a in axis))
    rv = [a / n * angle for a in axis] if n > 1e-12 else [0.0, 0.0, 0.0]
    return [t[0][3], t[1][3], t[2][3]] + rv


def close(a, b, tol):
    return len(a) == len(b) and all(abs(x - y) <= tol for x, y in zip(a, b))


def wait_for(what, ok, timeout=30.0):
    """Waits for a condition (a safety limit against a hung emulator, not a timing check)."""
    end = time.monotonic() + timeout
    while not ok():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def wait_controller_s(r, seconds):
    """Waits until the controller's own clock (the RTDE timestamp) has advanced by `seconds`."""
    start = r.getTimestamp()
    wait_for(f"{seconds} s of controller time", lambda: r.getTimestamp() - start >= seconds)


def send_script(text, port=30002):
    with socket.create_connection((HOST, port), timeout=10) as s:
        s.sendall(text.encode())


def dashboard(cmd):
    with socket.create_connection((HOST, 29999), timeout=10) as s:
        f = s.makefile("rw")
        f.readline()
        f.write(cmd + "\n")
        f.flush()
        return f.readline().strip()


def stats():
    return json.loads(dashboard("emulator stats"))


def case_receive(rate):
    r = rtde_receive.RTDEReceiveInterface(HOST)  # default variables, frequency from the version
    assert r.isConnected()
    q, qd = r.getActualQ(), r.getActualQd()
    assert close(q, Q_REF, 1e-9), f"actual_q {q}"
    assert close(qd, [0.0] * 6, 1e-12), f"actual_qd {qd}"
    assert close(r.getTargetQ(), Q_REF, 1e-9) and close(r.getTargetQd(), [0.0] * 6, 1e-12)
    pose, expected = r.getActualTCPPose(), flange_pose(Q_REF)
    assert close(pose, expected, 1e-6), f"actual_TCP_pose {pose}, forward kinematics {expected}"
    assert math.sqrt(sum(x * x for x in pose[3:])) > 0.1, f"TCP rotation {pose[3:]}"
    assert close(r.getActualTCPSpeed(), [0.0] * 6, 1e-9)
    assert r.getRobotMode() == 7, f"robot_mode {r.getRobotMode()} (7 = running)"
    assert r.getSafetyMode() == 1, f"safety_mode {r.getSafetyMode()} (1 = normal)"
    assert r.getRuntimeState() == 1, f"runtime_state {r.getRuntimeState()} (1 = stopped, no program)"
    assert r.getRobotStatus() & 1 == 1, f"robot_status_bits {r.getRobotStatus()} (bit 0: power on)"
    assert r.getSafetyStatusBits() & 1 == 1, f"safety_status_bits {r.getSafetyStatusBits()}"
    assert not r.isProtectiveStopped() and not r.isEmergencyStopped()
    assert all(m == 253 for m in r.getJointMode()), f"joint_mode {r.getJointMode()}"
    assert all(20.0 < t < 60.0 for t in r.getJointTemperatures())
    assert 40.0 < r.getActualMainVoltage() < 56.0
    # The timestamp advances one control period per package: 8 ms on a CB3, 2 ms on an e-Series.
    # This loop may miss packages on a busy machine (then a step spans several periods), so it
    # samples 0.3 s windows until it has 20 steps and one of them spans two packages in a row,
    # one period apart (10 s at most): a stream at another rate never shows that step.
    dt = 1.0 / rate
    stamps, diffs, periods = [], [], []
    deadline = time.monotonic() + 10.0
    while (len(diffs) <= 20 or periods[0] != 1) and time.monotonic() < deadline:
        window = []
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            t = r.getTimestamp()
            if not window or t != window[-1]:
                window.append(t)
            time.sleep(0.0005)
        stamps += window
        diffs += [b - a for a, b in zip(window, window[1:])]
        periods = sorted(round(d / dt) for d in diffs)
    assert len(diffs) > 20, f"only {len(stamps)} timestamps"
    assert all(d > 0 and abs(d / dt - round(d / dt)) < 1e-3 for d in diffs), f"steps {diffs[:20]}"
    assert periods[0] == 1, f"no two timestamps one period ({dt} s) apart in 10 s: steps {periods[:20]} periods"
    # A program moving joint 5 shows in q, qd and the TCP speed.
    send_script("speedj([0, 0, 0, 0, 0, 0.3], 3.0, 0.5)\n")
    wait_for("joint 5 moving", lambda: r.getActualQd()[5] > 0.29)
    assert r.getRuntimeState() == 2, f"runtime_state {r.getRuntimeState()} while the program runs (2 = playing)"
    assert r.getRobotStatus() & 2 == 2, "robot_status_bits bit 1: program running"
    assert abs(math.sqrt(sum(x * x for x in r.getActualTCPSpeed()[3:])) - r.getActualQd()[5]) < 0.02
    wait_for("the program to end and the arm to stop", lambda: r.getRuntimeState() == 1 and r.getActualQd()[5] == 0.0)
    moved = r.getActualQ()[5] - Q_REF[5]
    assert 0.1 < moved < 0.2, f"joint 5 moved {moved} rad (0.3 rad/s for ~0.5 s)"
    r.disconnect()
    return {"timestamps": len(stamps), "dt": diffs[0], "moved": moved}


IO_PROGRAM = """def io_echo():
  while True:
    write_output_integer_register(12, read_input_integer_register(18) * 2)
    write_output_float_register(12, read_input_float_register(19) + 1.0)
    sync()
  end
end
"""


def case_io(rate):
    send_script(IO_PROGRAM)
    io = rtde_io.RTDEIOInterface(HOST)
    r = rtde_receive.RTDEReceiveInterface(HOST, -1.0, ["output_int_register_12", "output_double_register_12",
                                                       "actual_digital_output_bits", "target_speed_fraction",
                                                       "runtime_state", "timestamp"])
    wait_for("the echo program to run", lambda: r.getRuntimeState() == 2)
    assert io.setInputIntRegister(18, 21)
    assert io.setInputDoubleRegister(19, 1.25)
    wait_for("the program to echo register 18", lambda: r.getOutputIntRegister(12) == 42)
    wait_for("the program to echo register 19", lambda: r.getOutputDoubleRegister(12) == 2.25)
    assert io.setStandardDigitalOut(2, True) and io.setStandardDigitalOut(5, True)
    wait_for("digital outputs 2 and 5", lambda: r.getActualDigitalOutputBits() & 0xFF == 0b100100)
    assert io.setStandardDigitalOut(2, False)
    wait_for("digital output 2 off", lambda: r.getActualDigitalOutputBits() & 0xFF == 0b100000)
    assert io.setSpeedSlider(0.4)
    wait_for("speed slider 0.4", lambda: abs(r.getTargetSpeedFraction() - 0.4) < 1e-12)
    io.disconnect()
    r.disconnect()
    return {"echo": 42}


COUNT_PROGRAM = """def count():
  n = 0
  while True:
    n = n + 1
    write_output_integer_register(13, n)
    sync()
  end
end
"""


def case_dashboard(rate, programs):
    with open(os.path.join(programs, "count.script"), "w") as f:
        f.write(COUNT_PROGRAM)
    d = dashboard_client.DashboardClient(HOST)
    d.connect()
    assert d.isConnected()
    version = d.polyscopeVersion()
    assert ("5.11" if rate == 500 else "3.15") in version, f"PolyscopeVersion {version!r}"
    if rate == 500:
        assert d.isInRemoteControl()
        assert d.getSerialNumber().isdigit()
    assert d.getRobotModel() == "UR5"
    assert d.robotmode() == "Robotmode: RUNNING", d.robotmode()
    assert d.safetymode() == "Safetymode: NORMAL", d.safetymode()
    assert d.safetystatus() == "Safetystatus: NORMAL", d.safetystatus()
    d.powerOff()
    assert d.robotmode() == "Robotmode: POWER_OFF", d.robotmode()
    d.powerOn()
    assert d.robotmode() == "Robotmode: IDLE", d.robotmode()
    d.brakeRelease()
    assert d.robotmode() == "Robotmode: RUNNING", d.robotmode()
    r = rtde_receive.RTDEReceiveInterface(HOST, -1.0, ["output_int_register_13", "runtime_state"])
    d.loadURP("count.script")
    assert "count.script" in d.getLoadedProgram(), d.getLoadedProgram()
    d.play()
    wait_for("the loaded program to run", lambda: r.getOutputIntRegister(13) > 10)
    assert d.running()
    assert d.programState().startswith("PLAYING count.script"), d.programState()
    d.pause()
    wait_for("paused", lambda: r.getRuntimeState() == 4)
    assert d.programState().startswith("PAUSED"), d.programState()
    held = r.getOutputIntRegister(13)
    time.sleep(0.1)
    assert r.getOutputIntRegister(13) == held, "a paused program does not run"
    d.play()
    wait_for("resumed", lambda: r.getOutputIntRegister(13) > held)
    d.stop()
    wait_for("stopped", lambda: r.getRuntimeState() == 1)
    assert not d.running()
    assert d.programState().startswith("STOPPED"), d.programState()
    d.closeSafetyPopup()
    d.unlockProtectiveStop()
    d.popup("rehearsal")
    d.closePopup()
    d.addToLog("from the acceptance test")
    d.disconnect()
    r.disconnect()
    return {"version": version}


def case_control(rate):
    r = rtde_receive.RTDEReceiveInterface(HOST)
    c = rtde_control.RTDEControlInterface(HOST)  # uploads its control script to the real-time port
    assert c.isConnected() and c.isProgramRunning(), "the control script runs"
    started = stats()["programs_started"]
    assert started >= 1, "the emulator ran the uploaded script"
    # speedJ: joint 0 at 0.2 rad/s until speedStop.
    q0 = r.getActualQ()
    assert c.speedJ([0.2, 0, 0, 0, 0, 0], 1.0, 0.0)
    wait_for("joint 0 at 0.2 rad/s", lambda: abs(r.getActualQd()[0] - 0.2) < 1e-6)
    # 0.3 s on the controller's clock, not this process's: on a busy machine the emulator's
    # ticks run late, and a wall-clock sleep then spans fewer of them.
    wait_controller_s(r, 0.3)
    c.speedStop(2.0)
    wait_for("the arm at rest", lambda: r.getActualQd() == [0.0] * 6)
    moved = r.getActualQ()[0] - q0[0]
    assert 0.06 < moved, f"joint 0 moved {moved} rad under speedJ"
    # stopJ: an asynchronous moveJ, stopped on the way.
    far = list(r.getActualQ())
    far[5] += 1.5
    start = r.getActualQ()[5]
    assert c.moveJ(far, 0.5, 1.0, True)
    wait_for("joint 5 moving", lambda: r.getActualQd()[5] > 0.1)
    c.stopJ(2.0)
    wait_for("stopJ to stop the arm", lambda: r.getActualQd() == [0.0] * 6)
    stopped_at = r.getActualQ()[5] - start
    assert 0.0 < stopped_at < 1.4, f"stopJ stopped joint 5 after {stopped_at} rad of the 1.5"
    # moveJ: blocking, to where it should.
    goal = list(Q_REF)
    goal[0] += 0.1
    goal[3] -= 0.2
    goal[5] += 0.4
    assert c.moveJ(goal, 1.0, 1.4)
    # Blocking: it returns at the end of the motion, not at its start 0.4 rad away. This
    # receive interface is a connection of its own, so on a busy machine its newest package
    # can be a few ticks older than the one the control interface saw the motion end in.
    q = r.getActualQ()
    assert close(q, goal, 0.05), f"moveJ returned with the arm at {q}, goal {goal}"
    wait_for("the arm at rest", lambda: r.getActualQd() == [0.0] * 6)
    q = r.getActualQ()
    assert close(q, goal, 1e-6), f"moveJ ended at {q}, goal {goal}"
    assert close(r.getActualTCPPose(), flange_pose(goal), 1e-6)
    c.stopScript()
    c.disconnect()
    r.disconnect()
    return {"speedj_moved": moved, "stopj_at": stopped_at, "programs_started": started}


def main():
    binary, rate, case = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    programs = tempfile.mkdtemp(prefix="ur5-programs-")
    log = open(os.path.join(programs, "emulator.log"), "w")
    box = ["--box-low", "-10,-10,-10", "--box-high", "10,10,10"]
    emu = subprocess.Popen([binary, "--host", HOST, "--rate-hz", str(rate), "--programs-dir", programs] + box,
                           stdout=subprocess.PIPE, stderr=log, text=True)
    try:
        line = emu.stdout.readline()
        assert line.startswith("ur5-emulator "), f"emulator did not start: {line!r}"
        t0 = time.monotonic()
        if case == "dashboard":
            facts = case_dashboard(rate, programs)
        else:
            facts = {"receive": case_receive, "io": case_io, "control": case_control}[case](rate)
        facts["case_s"] = round(time.monotonic() - t0, 3)
        print("ok", case, json.dumps(facts), flush=True)
    except BaseException:
        log.flush()
        with open(os.path.join(programs, "emulator.log")) as f:
            sys.stderr.write("---- emulator log ----\n" + f.read()[-6000:] + "\n")
        raise
    finally:
        emu.kill()
        emu.wait()


if __name__ == "__main__":
    main()
