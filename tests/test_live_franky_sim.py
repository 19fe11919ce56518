"""`pbsc demo --robot franky-sim` (robot/frankysim.py) with real processes: a fresh franky-sim
started with the demo, the FR3 backend connected to it with the settings it needs, the arm moved
by an autopilot session over REST, franky-sim gone once the demo ends (stopped or killed); and
libfranka's refusal of this machine's kernel, which has no real-time capabilities, said in one
line naming the setting and docs/franka.md (docs/franka.md)."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import wait_until

from app.tools.harness import (
    READY_TIMEOUT,
    DemoOptions,
    DemoProcess,
    free_port,
    start_demo,
    stop_demo,
)
from robot.frankysim import FRANKY_SIM_START_TIMEOUT, INSTALL, FrankySim, installed

pytestmark = [pytest.mark.franka, pytest.mark.slow]

needs_franky_sim = pytest.mark.skipif(
    not (installed("franky_sim") and installed("pylibfranka")),
    reason=f"franky-sim or pylibfranka is not installed ({INSTALL})",
)

HOME = (0.554, 0.0, 0.521)
"""franky-sim's EE at its home pose (m), where a fresh one starts."""

SUMMARY = re.compile(r"^franky-sim \(pid (\d+)\) on (\S+), fresh at its home pose; (.*)$", re.M)

ROOT = Path(__file__).resolve().parents[1]


def gone(pid: int) -> bool:
    """Whether process `pid` has ended (no longer listed, or a zombie waiting for its reaper)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


def descendants(pid: int) -> set[int]:
    """The processes below `pid` now (its children, theirs, ...)."""
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def start(tmp_path: Path) -> tuple[DemoProcess, int, str]:
    """`pbsc demo --robot franky-sim --no-viewer`, once REST answers; franky-sim's pid and what
    the line about it says after its address."""
    log = tmp_path / "demo.log"
    with log.open("w") as output:
        options = DemoOptions(data=tmp_path / "data", no_viewer=True, robot="franky-sim")
        demo = start_demo(options, output, timeout=FRANKY_SIM_START_TIMEOUT + READY_TIMEOUT)
    said = log.read_text()
    found = SUMMARY.search(said)
    assert found is not None, said
    pid = int(found.group(1))
    assert not gone(pid) and pid in descendants(demo.process.pid)
    assert b"franky_sim" in Path(f"/proc/{pid}/cmdline").read_bytes()
    return demo, pid, found.group(3)


def state(http: httpx.Client, sid: str) -> dict:
    got = http.get(f"/api/sessions/{sid}/state").json()
    assert got["safety_ok"], got["safety_message"]
    return got


@needs_franky_sim
def test_franky_sim_starts_with_the_demo_the_autopilot_moves_it_and_it_stops_with_it(
    tmp_path: Path,
) -> None:
    demo, pid, settings = start(tmp_path)
    try:
        assert settings == (
            "the FR3 backend connects with enforce_realtime false, load_mass 0 kg, "
            "virtual_person true (docs/franka.md)"
        )
        with httpx.Client(base_url=demo.base, timeout=30) as http:
            sid = http.post("/api/sessions", json={"autopilot": True}).json()["id"]
            first = np.array(state(http, sid)["x"])
            np.testing.assert_allclose(first, HOME, atol=2e-3)  # a fresh franky-sim
            assert http.post(f"/api/sessions/{sid}/trial", json={"action": "start"}).is_success

            def moved() -> list[float] | None:
                x = state(http, sid)["x"]
                return x if np.linalg.norm(np.subtract(x, first)) > 0.01 else None

            left = np.array(wait_until(moved, 60.0, "the autopilot to move the arm 1 cm"))
    finally:
        status = stop_demo(demo.process, signal.SIGINT, 30.0)
    assert status == 0
    wait_until(lambda: gone(pid), 20.0, f"franky-sim (pid {pid}) to end with the demo")
    # the arm was left off its home pose: the next test's demo must start at home nonetheless
    assert np.linalg.norm(left - np.array(HOME)) > 5e-3


@needs_franky_sim
def test_a_killed_demo_takes_franky_sim_with_it_and_the_next_starts_at_home(
    tmp_path: Path,
) -> None:
    demo, pid, _ = start(tmp_path)
    below = descendants(demo.process.pid)
    try:
        with httpx.Client(base_url=demo.base, timeout=30) as http:
            sid = http.post("/api/sessions", json={"autopilot": False}).json()["id"]
            np.testing.assert_allclose(state(http, sid)["x"], HOME, atol=2e-3)
    finally:
        demo.process.send_signal(signal.SIGKILL)
        demo.process.wait(30)
    wait_until(lambda: gone(pid), 20.0, f"franky-sim (pid {pid}) to end with the killed demo")
    wait_until(
        lambda: all(gone(p) for p in below), 30.0, f"the demo's processes {sorted(below)} to end"
    )  # fmt: skip


def realtime_kernel() -> bool:
    try:
        return Path("/sys/kernel/realtime").read_text().strip() == "1"
    except OSError:
        return False


@needs_franky_sim
@pytest.mark.skipif(realtime_kernel(), reason="a real-time kernel: libfranka refuses nothing")
def test_the_refusal_of_a_kernel_without_real_time_names_the_setting_and_the_doc(
    tmp_path: Path,
) -> None:
    sim = FrankySim.start()  # `--robot franka` at it, without "enforce_realtime": false
    try:
        result = subprocess.run(
            [sys.executable, "-m", "app.cli", "demo", "--robot", "franka", "--robot-ip",
             sim.host, "--no-viewer", "--data", str(tmp_path), "--api-port", str(free_port())],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        sim.stop()
    assert gone(sim.pid) and not sim.params_file.exists()
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(
        f"pbsc demo: the FR3 at {sim.host}: libfranka: Running kernel does not have realtime "
        "capabilities."
    ), result.stderr
    assert '"enforce_realtime": false in a --franka-params file' in result.stderr
    assert "docs/franka.md" in result.stderr and "Traceback" not in result.stdout


BLOCKED = """
import sys
for name in sys.argv.pop(1).split(","):
    sys.modules[name] = None  # as if not installed: import and find_spec fail
from app.cli import main
sys.exit(main())
"""


@pytest.mark.parametrize(
    ("blocked", "robot", "said"),
    [
        ("franky_sim", "franky-sim", "--robot franky-sim: franky-sim is not installed"),
        ("pylibfranka", "franka", "--robot franka: pylibfranka is not installed"),
    ],
)
def test_a_missing_package_is_one_line_naming_the_extra(
    blocked: str, robot: str, said: str, tmp_path: Path
) -> None:
    extra = ["--robot-ip", "192.0.2.1"] if robot == "franka" else []
    result = subprocess.run(
        [sys.executable, "-c", BLOCKED, blocked, "demo", "--robot", robot, *extra,
         "--no-viewer", "--data", str(tmp_path), "--api-port", str(free_port())],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr == f'pbsc demo: {said}: pip install "pbsc[franka]"\n'
