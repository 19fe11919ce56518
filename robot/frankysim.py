"""franky-sim, the MuJoCo FR3 behind libfranka's network protocol, in a process of its own: what
`pbsc demo --robot franky-sim` starts and connects `robot.franka.FrankaRobot` to
(docs/franka.md).

    sim = FrankySim.start()                # answering on a free loopback address
    arm = FrankaRobot(sim.host, sim.params)
    ...
    sim.stop()                             # also at this interpreter's exit, and if it dies

A fresh franky-sim every time: one keeps its arm where the last client left it (a demo that
drifted up hands the next one a raised start pose), in memory only, so a new process starts at
its home pose, q = (0, 0, 0, -1.57, 0, 1.57, 0.785), EE (0.554, 0, 0.521) m. It binds the first
loopback address whose ports 1337 and 1338 are free (franky-sim's own choice, race-free), and runs
in a session of its own (a terminal's Ctrl-C reaches the demo, which ends its motion first); it is
killed when the process that started it ends in any way (Linux's PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import atexit
import collections
import importlib.util
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from controller.errors import PbscError
from controller.params import ParameterError
from robot.params import COMMAND_PORT, FrankaParams

INSTALL = 'pip install "pbsc[franka]"'
"""What installs franky-sim and pylibfranka (the [franka] extra)."""

SETTINGS: dict[str, Any] = {"enforce_realtime": False, "load_mass": 0.0, "virtual_person": True}
"""The FrankaParams franky-sim needs: no real-time kernel here (libfranka's kIgnore); no cuff
load (franky-sim adds a load to its gravity model only, not to its MuJoCo arm, which then
floats up 4-5 mm/s); the simulated person's force added to the measurement (franky-sim reports
no external force, so the mouse would move nothing)."""

FRANKY_SIM_START_TIMEOUT = 120.0
"""Wall time (s) franky-sim may take to answer (it imports MuJoCo and pinocchio and builds its
scene: about 5 s here, much longer on a loaded machine). A liveness bound."""

FRANKY_SIM_STOP_TIMEOUT = 10.0
"""Wall time (s) franky-sim may take to end after SIGINT before it is killed."""


_READY = re.compile(r"Connect to the server using '([^']+)'")
"""franky-sim's line once it serves (its 1 kHz loop starts right after)."""

_CHILD = """\
import ctypes, os, signal, sys
try:
    ctypes.CDLL(None).prctl(1, signal.SIGKILL)
except (OSError, AttributeError):
    pass
if os.getppid() != int(sys.argv.pop(1)):
    sys.exit(0)
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.argv[0] = "franky-sim"
from franky_sim.run_server import main
main()
"""
"""`franky-sim ARGS`, bound to the life of the process that starts it (`python -c _CHILD PID
ARGS`): killed when that process ends, even by SIGKILL (Linux's prctl PR_SET_PDEATHSIG, 1;
nothing elsewhere), and not started if it has already ended (its parent is no longer PID). SIGINT
raises KeyboardInterrupt (franky-sim's clean shutdown) even where the starter's starter ignored it
(a shell's background job)."""


_PARAMS_PREFIX = "pbsc-franky-sim-"
"""Name of a params file, before the starter's pid (tempfile's folder)."""


def _remove_stale_params() -> None:
    """Remove the params files of starters that were killed (`stop` removes the others); where
    /proc lists the processes (Linux) only."""
    if not Path("/proc/self").exists():
        return
    for path in Path(tempfile.gettempdir()).glob(f"{_PARAMS_PREFIX}*-*.json"):
        pid = path.name[len(_PARAMS_PREFIX) :].split("-", 1)[0]
        if pid.isdigit() and not Path(f"/proc/{pid}").exists():
            path.unlink(missing_ok=True)


class FrankySimError(PbscError, RuntimeError):
    """franky-sim is not installed, did not start, or its settings are wrong; one line."""


def missing() -> str | None:
    """What is missing for franky-sim and the FR3 backend, with the command that installs it;
    None if both are installed."""
    absent = [name for name in ("franky_sim", "pylibfranka") if not installed(name)]
    if not absent:
        return None
    names = " and ".join(name.replace("_", "-") for name in absent)
    return f"{names} {'is' if len(absent) == 1 else 'are'} not installed: {INSTALL}"


def installed(module: str) -> bool:
    """Whether `module` can be imported (found, not imported: franky-sim loads MuJoCo)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a parent missing, or a module set to None
        return False


def settings(params_file: Path | None) -> FrankaParams:
    """SETTINGS, with the fields of the JSON object in `params_file` (if any) over them;
    FrankySimError naming the file and what is wrong."""
    values: dict[str, Any] = dict(SETTINGS)
    if params_file is not None:
        try:
            given = json.loads(params_file.read_text(encoding="utf-8"))
        except (OSError, ValueError) as error:
            raise FrankySimError(f"--franka-params {params_file}: {error}") from None
        if not isinstance(given, dict):
            raise FrankySimError(f"--franka-params {params_file}: must be an object of fields")
        values.update(given)
    try:
        return FrankaParams.from_dict(values)
    except ParameterError as error:  # the file's: SETTINGS are valid
        raise FrankySimError(f"--franka-params {params_file}: {error}") from None


class FrankySim:
    """A running franky-sim (`start`): its `host`, `process`, the `params` to connect with and
    `params_file`, the same as JSON (for `pbsc demo`'s loop process)."""

    def __init__(
        self, process: subprocess.Popen[str], host: str, params: FrankaParams, params_file: Path
    ) -> None:
        self.process = process
        self.host = host
        self.params = params
        self.params_file = params_file

    @classmethod
    def start(
        cls, params_file: Path | None = None, timeout: float = FRANKY_SIM_START_TIMEOUT
    ) -> FrankySim:
        """Start a fresh `franky-sim -s mujoco` (its default "auto" needs Genesis) and return it
        once its command port answers; FrankySimError (one line) if it is not installed, ends
        first or does not answer within `timeout` (s; then it is stopped). `params_file`: JSON
        of FrankaParams fields over SETTINGS (`settings`). It is stopped at this interpreter's
        exit at the latest, and killed if this process dies; Linux ties that to the thread that
        starts it, so start it from one that lives as long (the main thread)."""
        absent = missing()
        if absent is not None:
            raise FrankySimError(absent)
        params = settings(params_file)
        _remove_stale_params()
        fd, name = tempfile.mkstemp(prefix=f"{_PARAMS_PREFIX}{os.getpid()}-", suffix=".json")
        with os.fdopen(fd, "w", encoding="utf-8") as file:
            json.dump(params.as_dict(), file)
        process = subprocess.Popen(
            [sys.executable, "-c", _CHILD, str(os.getpid()), "-s", "mujoco"],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        sim = cls(process, "", params, Path(name))
        atexit.register(sim.stop)
        said: collections.deque[str] = collections.deque(maxlen=20)
        ready: list[str] = []
        event = threading.Event()
        threading.Thread(
            target=_drain, args=(process, said, ready, event), name="franky-sim", daemon=True
        ).start()
        deadline = time.monotonic() + timeout
        event.wait(timeout)
        while ready and time.monotonic() < deadline and process.poll() is None:
            try:
                socket.create_connection((ready[0], COMMAND_PORT), timeout=1.0).close()
            except OSError:
                time.sleep(0.1)
                continue
            sim.host = ready[0]
            return sim
        ended = process.poll()
        sim.stop()
        last = " / ".join(line for line in said if line.strip())[-300:]
        why = f"ended (exit {ended})" if ended is not None else f"no answer in {timeout:g} s"
        raise FrankySimError(f"franky-sim did not start: {why}" + (f": {last}" if last else ""))

    @property
    def pid(self) -> int:
        return self.process.pid

    @property
    def summary(self) -> str:
        """One line: where it serves, and the settings the FR3 backend connects with."""
        p = self.params
        return (
            f"franky-sim (pid {self.pid}) on {self.host}, fresh at its home pose; the FR3 backend "
            f"connects with enforce_realtime {str(p.enforce_realtime).lower()}, load_mass "
            f"{p.load_mass:g} kg, virtual_person {str(p.virtual_person).lower()} "
            "(docs/franka.md)"
        )

    def stop(self) -> int | None:
        """End franky-sim (SIGINT, SIGKILL after FRANKY_SIM_STOP_TIMEOUT) and remove the params
        file; its exit status. Idempotent."""
        atexit.unregister(self.stop)
        process = self.process
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(FRANKY_SIM_STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self.params_file.unlink(missing_ok=True)
        return process.returncode


def _drain(
    process: subprocess.Popen[str], said: collections.deque[str], ready: list[str],
    event: threading.Event,
) -> None:  # fmt: skip
    """Read franky-sim's output to its end (a full pipe would block it), keeping its last lines
    in `said`; at its ready line put the address in `ready`; set `event` then or at its end."""
    assert process.stdout is not None  # stdout=PIPE
    for line in process.stdout:
        said.append(line.rstrip())
        found = _READY.search(line)
        if found and not ready:
            ready.append(found.group(1))
            event.set()
    event.set()
