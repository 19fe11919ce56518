"""FrankaRobot (robot/franka.py) against franky-sim, a MuJoCo server speaking the libfranka
network protocol, started here on a free loopback address (docs/franka.md)."""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until

pf = pytest.importorskip("pylibfranka", reason="pylibfranka is not installed (pip install .[test])")
if shutil.which("franky-sim") is None:
    pytest.skip("franky-sim is not installed (pip install .[test])", allow_module_level=True)

from app.tools.harness import free_port, stop_demo  # noqa: E402
from robot.franka import COMMAND_PORT, FrankaConnectionError, FrankaRobot, person_force  # noqa: E402
from robot.params import FrankaParams  # noqa: E402
from robot.robot import Robot  # noqa: E402
from robot.seam import Arm  # noqa: E402

pytestmark = [pytest.mark.franka, pytest.mark.slow]

SIM = FrankaParams(enforce_realtime=False, load_mass=0.0, bias_samples=20)
"""For franky-sim: no real-time kernel here, and its MuJoCo arm carries no cuff (a load set
on it is added to its gravity model only, and pushes the arm up: docs/franka.md)."""

TOLERANCE = 1e-3
"""Largest gap between the EE's displacement and the integral of the commanded velocity, per
axis, at every step of a move along x (m): franky-sim's velocity servo lags ~0.5 mm there."""


def free_loopback() -> str:
    """A loopback address whose ports 1337 and 1338 (the arm's and the gripper's) are free."""
    for last in range(20, 250):
        host = f"127.0.0.{last}"
        try:
            for port in (COMMAND_PORT, COMMAND_PORT + 1):
                with socket.socket() as s:
                    s.bind((host, port))
        except OSError:
            continue
        return host
    raise RuntimeError("no free loopback address for franky-sim")


def start_sim() -> tuple[subprocess.Popen[str], str]:
    """`franky-sim -s mujoco` (its default "auto" needs Genesis) on a free loopback address,
    once it says it serves (its loop starts right after that line)."""
    host = free_loopback()
    process = subprocess.Popen(
        ["franky-sim", "-s", "mujoco", "--hostname", host],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    assert process.stdout is not None
    lines = []
    for line in process.stdout:  # ends when the process does
        lines.append(line)
        if line.startswith("Connect to the server using"):
            time.sleep(0.2)
            return process, host
    process.wait()
    raise RuntimeError(f"franky-sim did not start: {''.join(lines)}")


@pytest.fixture(autouse=True)
def own_scheduling() -> Iterator[None]:
    """libfranka raises the thread that starts a motion to SCHED_FIFO 99 (a control loop of its
    own); give this test process its scheduling back after each test, or every process the
    later tests start (servers, Chromium) would inherit it and starve the live loop."""
    policy, priority = os.sched_getscheduler(0), os.sched_getparam(0)
    yield
    os.sched_setscheduler(0, policy, priority)


@pytest.fixture(scope="module")
def sim() -> Iterator[str]:
    """The address of a franky-sim shared by this module's tests (one client at a time)."""
    process, host = start_sim()
    yield host
    stop_demo(process, signal.SIGINT, 10.0)


@pytest.fixture
def arm(sim: str) -> Iterator[FrankaRobot]:
    robot = FrankaRobot(sim, SIM)
    yield robot
    robot.close()


def run_profile(
    arm: FrankaRobot, velocity: Callable[[float], np.ndarray], seconds: float
) -> tuple[np.ndarray, np.ndarray]:
    """Command `velocity(t)` (m/s, (3,); t the arm's clock since the first state, s) at each
    step until the arm's clock has run `seconds`; the EE displacement sensed before each
    command ((n, 3), m) and the requested one up to it ((n, 3), m): each command integrated
    over the arm's clock until the next state. Timed by the arm's clock, not by a count of
    steps: a step this busy machine runs late is one more period the arm holds that command
    (the real arm would abort), and the profile still ends where the arm's time says."""
    xs, ts, vs = [], [], []
    while not ts or ts[-1] - ts[0] < seconds:
        state = arm.sense()
        assert state.safety_ok, state.safety_message
        xs.append(state.x.copy())
        ts.append(arm.time)
        vs.append(np.asarray(velocity(ts[-1] - ts[0]), dtype=float))
        arm.command(vs[-1])
    x, t, v = np.array(xs), np.array(ts), np.array(vs)
    steps = np.diff(t)[:, None] * v[:-1]
    return x - x[0], np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])


def sine(
    amplitude: float, frequency: float, axis: int = 0, until: float = math.inf
) -> Callable[[float], np.ndarray]:
    """v(t): `amplitude` sin(2 pi `frequency` t) (m/s) along `axis` up to `until` s, 0 after."""

    def velocity(t: float) -> np.ndarray:
        v = np.zeros(3)
        if t < until:
            v[axis] = amplitude * math.sin(2 * math.pi * frequency * t)
        return v

    return velocity


def test_connects_and_reads_the_state(arm: FrankaRobot) -> None:
    assert isinstance(arm, Arm)
    assert isinstance(Robot(), Arm)
    state = arm.sense()
    assert state.safety_ok and state.safety_message == ""
    np.testing.assert_allclose(state.q, (0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785), atol=0.01)
    np.testing.assert_allclose(arm.ee_home, (0.554, 0.0, 0.521), atol=0.01)
    np.testing.assert_allclose(state.x, arm.ee_home, atol=1e-3)
    np.testing.assert_array_equal(state.f, 0.0)  # franky-sim reports no external force


def test_a_velocity_profile_moves_the_ee_as_commanded(arm: FrankaRobot) -> None:
    """Half a period of a 5 cm/s sine at 0.5 Hz, then rest: 2A/omega = 31.8 mm along x."""
    moved, requested = run_profile(arm, sine(0.05, 0.5, until=1.0), 1.3)
    np.testing.assert_allclose(requested[-1], (2 * 0.05 / math.pi, 0, 0), atol=2e-3)
    assert np.abs(moved - requested).max() < TOLERANCE
    rotation = arm._pose[:3, :3]
    angle = math.acos(min(1.0, (np.trace(arm._rotation_reference @ rotation.T) - 1) / 2))
    assert angle < 1e-3  # the orientation held


def test_a_whole_period_sine_moves_the_ee_and_brings_it_back(arm: FrankaRobot) -> None:
    """The issue's probe: a 5 cm/s sine over 2 s at 0.5 Hz. The EE goes 31.8 mm out and comes
    back: compared start to end it "did not move"."""
    moved, requested = run_profile(arm, sine(0.05, 0.5), 2.0)
    assert moved[:, 0].max() > 0.030
    assert abs(moved[-1, 0]) < TOLERANCE
    assert np.abs(moved - requested).max() < TOLERANCE


def test_stop_latches_until_recover(arm: FrankaRobot) -> None:
    run_profile(arm, lambda t: np.array([0.05, 0.0, 0.0]), 0.2)
    arm.stop("watchdog: test")
    assert not arm.reflex.ok and arm.reflex.message == "watchdog: test"
    start = arm.sense().x
    for _ in range(300):
        state = arm.sense()
        arm.command(np.array([0.05, 0.0, 0.0]))
    assert not state.safety_ok
    assert np.abs(state.x - start).max() < 2e-4
    arm.recover()
    moved, requested = run_profile(arm, sine(0.05, 0.5, axis=1), 1.0)  # along y
    # along y franky-sim's velocity servo (no position loop) falls ~10 % short: docs/franka.md
    assert np.abs(moved - requested).max() < 0.1 * requested[-1, 1]
    arm.reset()
    np.testing.assert_allclose(arm.sense().x, arm.ee_home, atol=FrankaParams().home_tolerance)


@pytest.fixture
def state(sim: str) -> pf.RobotState:
    """A real libfranka state, its force fields then set by the test."""
    return pf.Robot(sim, pf.RealtimeConfig.kIgnore).read_once()


def test_the_person_force_is_the_negated_bias_free_base_frame_wrench(state: pf.RobotState) -> None:
    out = np.zeros(3)
    bias = np.array([0.5, -1.0, 3.0])  # as reported at rest: model error, cuff, forearm
    # libfranka: the robot pushing the environment is positive, the person pushing +x negative
    state.O_F_ext_hat_K = [0.5 - 10.0, -1.0, 3.0 + 4.0, 0.3, 0.2, 0.1]
    state.K_F_ext_hat_K = [99.0, 99.0, 99.0, 0.0, 0.0, 0.0]  # stiffness frame: not used
    np.testing.assert_allclose(person_force(state, bias, 2.0, out), (10.0, 0.0, -4.0))
    state.O_F_ext_hat_K = [0.5 - 1.0, -1.0 + 1.0, 3.0, 0.0, 0.0, 0.0]  # |f| = 1.41 N
    np.testing.assert_array_equal(person_force(state, bias, 2.0, out), 0.0)
    np.testing.assert_allclose(person_force(state, bias, 1.0, out), (1.0, -1.0, 0.0))
    state.O_F_ext_hat_K = [0.5, -1.0, 3.0, 0.0, 0.0, 0.0]
    np.testing.assert_array_equal(person_force(state, bias, 0.0, out), 0.0)


def test_an_unreachable_address_is_one_line_within_the_timeout() -> None:
    closed = free_loopback()
    start = time.monotonic()
    with pytest.raises(FrankaConnectionError) as refused:
        FrankaRobot(closed, SIM.replace(connect_timeout=30.0))
    assert time.monotonic() - start < 10.0, "a refused connection waited for the timeout"
    assert str(refused.value) == f"cannot reach an FR3 at {closed}:1337: Connection refused"
    # A host that drops the connection request: a listener whose accept queue is full.
    silent = free_loopback()
    with socket.socket() as server:
        server.bind((silent, COMMAND_PORT))
        server.listen(0)
        queued = [socket.socket() for _ in range(4)]
        for s in queued:
            s.setblocking(False)
            s.connect_ex((silent, COMMAND_PORT))
        start = time.monotonic()
        with pytest.raises(FrankaConnectionError) as dropped:
            FrankaRobot(silent, SIM.replace(connect_timeout=0.5))
        assert 0.5 <= time.monotonic() - start < 20.0, "the timeout was not honoured"
        for s in queued:
            s.close()
    assert str(dropped.value) == f"no FR3 answers at {silent}:1337 within 0.5 s"
    assert "\n" not in str(dropped.value)


DRIVER = """
import sys, numpy as np
from robot.franka import FrankaRobot
from robot.params import FrankaParams
arm = FrankaRobot(sys.argv[1], FrankaParams(enforce_realtime=False, load_mass=0.0,
                                            bias_samples=20))
for i in range(30000):
    state = arm.sense()
    arm.command(np.array([0.05, 0.0, 0.0]))
    if i == 300:
        print("moving", float(state.xd[0]), flush=True)
"""


def test_killing_the_controlling_process_mid_motion_leaves_the_arm_at_rest() -> None:
    process, host = start_sim()  # its own server: a killed client can leave it unusable
    try:
        root = Path(__file__).resolve().parents[1]
        driver = subprocess.Popen(
            [sys.executable, "-c", DRIVER, host], cwd=root, stdout=subprocess.PIPE, text=True
        )
        assert driver.stdout is not None
        line = driver.stdout.readline().split()
        assert line[0] == "moving" and float(line[1]) > 0.04, line
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=10)
        time.sleep(0.5)  # franky-sim notices the closed connection on its next tick
        robot = pf.Robot(host, pf.RealtimeConfig.kIgnore)
        first = robot.read_once()
        time.sleep(0.2)
        later = robot.read_once()
        assert first.robot_mode == pf.RobotMode.Idle
        assert np.abs(later.dq).max() < 1e-3
        assert np.abs(np.subtract(later.O_T_EE, first.O_T_EE)[12:15]).max() < 1e-4
    finally:
        stop_demo(process, signal.SIGINT, 10.0)


def call(base: str, method: str, path: str, body: dict | None = None) -> dict:
    import json
    import urllib.request

    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(base + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})  # fmt: skip
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.loads(response.read())


def ended(state: dict) -> dict | None:
    """The state once its trial has ended, else None; the arm must stay safe meanwhile."""
    assert state["safety_ok"], state["safety_message"]
    return state if state["trial_status"] != "running" else None


def test_pbsc_demo_drives_the_arm_a_trial_in_each_mode_over_rest(sim: str, tmp_path: Path):
    """`pbsc demo --robot franka` against franky-sim: a headless session's simulated person
    (its force added to franky-sim's measurement, which has none) traces the circle, and a
    trial in each mode completes with its metrics."""
    import json

    params = tmp_path / "franky-sim.json"
    params.write_text(json.dumps({"enforce_realtime": False, "load_mass": 0.0,
                                  "bias_samples": 20, "virtual_person": True}))  # fmt: skip
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "demo", "--robot", "franka", "--robot-ip", sim,
         "--franka-params", str(params), "--no-viewer", "--api-port", str(port),
         "--data", str(tmp_path / "data")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    try:
        assert server.stdout is not None
        for line in server.stdout:
            if line.startswith("Ctrl-C stops"):
                break
        else:
            pytest.fail(f"pbsc demo ended: {server.wait()}")
        session = call(base, "POST", "/api/sessions", {"autopilot": True})
        sid = session["id"]
        for mode in ("standalone", "shared", "impedance"):
            call(base, "POST", f"/api/sessions/{sid}/mode", {"mode": mode})
            call(base, "POST", f"/api/sessions/{sid}/trial", {"action": "start"})
            state = wait_until(
                lambda: ended(call(base, "GET", f"/api/sessions/{sid}/state")), 120.0,
                f"{mode}: the trial to end",
            )  # fmt: skip
            assert state["trial_status"] == "completed", (mode, state["trial_status"])
            trial_id = state["trial_id"]
            metrics = wait_until(
                lambda t=trial_id: call(base, "GET", f"/api/trials/{t}").get("metrics"), 30.0,
                f"{mode}: the trial's metrics",
            )  # fmt: skip
            assert metrics["complete"] and metrics["loops_completed"] == 4, (mode, metrics)
    finally:
        stop_demo(server, signal.SIGINT, 30.0)


def test_pbsc_demo_with_an_unreachable_arm_says_so_in_one_line_and_exits_2(tmp_path: Path):
    closed = free_loopback()  # nothing listens on its port 1337
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "demo", "--robot", "franka", "--robot-ip", closed,
         "--no-viewer", "--data", str(tmp_path), "--api-port", str(free_port())],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and closed in result.stderr, result.stderr
    assert "Traceback" not in result.stderr + result.stdout
