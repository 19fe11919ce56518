"""`pbsc demo` in a subprocess, for the tools and the tests that drive it from outside: a free
port, the command line, the start (until REST answers, or until it prints "Ctrl-C stops."), and
the stop (a signal, then SIGKILL if it hangs).

    with open("server.log", "w") as log:
        demo = start_demo(DemoOptions(data=Path("data"), max_sessions=2), log)
    ...
    status = stop_demo(demo.process, signal.SIGTERM, 30.0)

`pbsc soak` starts its server so; tests/conftest.py builds its demo fixtures on these.
"""

from __future__ import annotations

import contextlib
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import IO

from controller.errors import PbscError

READY_TIMEOUT = 60.0
"""Wall time (s) a demo may take to answer REST, or to print "Ctrl-C stops."."""
READY_LINE = "Ctrl-C stops."
"""The line `pbsc demo` prints once it serves."""


class DemoNotStarted(PbscError, RuntimeError):
    """The demo exited, or did not answer within its time (then it was stopped), after it was
    started; `status` is its exit status."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


def free_port() -> int:
    """A port of 127.0.0.1 free a moment ago."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@dataclass(frozen=True)
class DemoOptions:
    """Options of a `pbsc demo` command line; each field is the option of its name (`max_sessions`
    is --max-sessions), None (False for a flag) leaves the demo's default."""

    api_port: int | None = None
    """--api-port: port of REST and the feedback page (start_demo: a free one)."""
    viser_port: int | None = None
    """--viser-port: port of the 3-D view (start_demo: a free one, unless no_viewer)."""
    data: Path | None = None
    """--data: folder of the database."""
    model: str | None = None
    """--model: "bundled", "menagerie" or an MJCF path."""
    max_sessions: int | None = None
    """--max-sessions: the session cap."""
    sessions_per_loop: int | None = None
    """--sessions-per-loop: sessions each loop process steps, at most."""
    loop_cpus: str | None = None
    """--loop-cpus: the loops' CPUs (e.g. "1" or "2-3")."""
    token: str | None = None
    """--token: access token of REST, the WebSocket and the feedback page."""
    no_viewer: bool = False
    """--no-viewer: REST and the feedback page only."""
    robot: str | None = None
    """--robot: "sim", "franka" or "franky-sim" (docs/franka.md)."""

    def to_argv(self) -> list[str]:
        """The options as `pbsc demo` arguments, in the fields' order."""
        argv: list[str] = []
        for field in fields(self):
            value = getattr(self, field.name)
            flag = "--" + field.name.replace("_", "-")
            if isinstance(value, bool):
                argv += [flag] if value else []
            elif value is not None:
                argv += [flag, str(value)]
        return argv


def demo_command(options: DemoOptions) -> list[str]:
    """`pbsc demo` with `options`, run by this interpreter from the source tree's `app`."""
    return [sys.executable, "-m", "app.cli", "demo", *options.to_argv()]


@dataclass(frozen=True)
class DemoProcess:
    """A started `pbsc demo` and where it serves."""

    process: subprocess.Popen
    options: DemoOptions
    """What it was started with, its ports filled in."""

    @property
    def base(self) -> str:
        """Base URL of REST and the feedback page."""
        return f"http://127.0.0.1:{self.options.api_port}"

    @property
    def viser(self) -> str | None:
        """URL of the 3-D view (None with no_viewer)."""
        return None if self.options.no_viewer else f"http://127.0.0.1:{self.options.viser_port}"


def answers(base: str) -> bool:
    """Whether the REST server at `base` answers GET /api/sessions with a status (any)."""
    try:
        with urllib.request.urlopen(f"{base}/api/sessions", timeout=1.0):
            return True
    except urllib.error.HTTPError:
        return True
    except OSError:
        return False


def start_demo(
    options: DemoOptions, output: int | IO[str] = subprocess.PIPE, timeout: float = READY_TIMEOUT
) -> DemoProcess:
    """Start `pbsc demo` with `options` on 127.0.0.1, on free ports where they are not given,
    its output (stdout and stderr) to `output` (a pipe, or a file open for writing); return it
    once REST answers. DemoNotStarted if it exits first, or does not answer within `timeout`
    (s; then it is stopped: stop_demo)."""
    options = replace(
        options,
        api_port=options.api_port or free_port(),
        viser_port=None if options.no_viewer else options.viser_port or free_port(),
    )
    process = subprocess.Popen(
        demo_command(options), stdout=output, stderr=subprocess.STDOUT, text=True
    )
    demo = DemoProcess(process, options)
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline and process.poll() is None:
            if answers(demo.base):
                return demo
            time.sleep(0.1)
    except BaseException:  # interrupted while it starts (Ctrl-C): it does not outlive the caller
        stop_demo(process, signal.SIGTERM, 10.0)
        raise
    exited = process.poll() is not None
    status = stop_demo(process, signal.SIGTERM, 10.0)
    said = process.communicate()[0] if output == subprocess.PIPE else None
    why = "it exited" if exited else f"no answer within {timeout} s; stopped"
    raise DemoNotStarted(
        f"the demo did not start ({why}, status {status})" + (f": {said}" if said else ""), status
    )


def stop_demo(process: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int:
    """Send `sig` to a demo (SIGINT or SIGTERM: it writes every sample, then exits) unless it
    has ended; SIGKILL if it has not ended within `timeout` (s). Its exit status."""
    if process.poll() is None:
        process.send_signal(sig)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


@dataclass(frozen=True)
class Printed:
    """What a started `pbsc demo` printed up to READY_LINE: the URLs it serves, and the
    lines."""

    viser: str | None
    """URL of the 3-D view (None with --no-viewer)."""
    api: str
    """Base URL of REST and the feedback page."""
    lines: list[str]


@contextlib.contextmanager
def printed_demo(
    command: Sequence[str | Path], cwd: Path | None = None, timeout: float = READY_TIMEOUT
) -> Iterator[tuple[subprocess.Popen, Printed]]:
    """Run `command` (a `pbsc demo ...`, e.g. an installed wheel's) in `cwd`, wait for its
    READY_LINE and read the addresses it printed; on leaving, SIGTERM (stop_demo, 20 s).
    DemoNotStarted if it exits first, or has not printed READY_LINE within `timeout` (s; it is
    then stopped)."""
    process = subprocess.Popen(
        [str(part) for part in command], cwd=cwd, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: queue.Queue[str | None] = queue.Queue()

    def read() -> None:
        assert process.stdout is not None  # stdout=PIPE
        for line in process.stdout:
            lines.put(line.rstrip("\n"))
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    seen: list[str] = []
    try:
        deadline = time.monotonic() + timeout
        while not seen or seen[-1] != READY_LINE:
            try:
                line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                stop_demo(process, signal.SIGTERM, 20.0)
                raise DemoNotStarted(
                    f"no {READY_LINE!r} within {timeout} s (a liveness bound); stopped; it "
                    "printed:\n" + "\n".join(seen),
                    process.wait(),
                ) from None
            if line is None:
                raise DemoNotStarted("the demo exited: " + "\n".join(seen), process.wait())
            seen.append(line)
        urls = {
            label: found.group(0)
            for line in seen
            for label in ("3-D view", "feedback page")
            if line.startswith(label) and (found := re.search(r"http://\S+", line))
        }
        yield process, Printed(urls.get("3-D view"), urls["feedback page"], seen)
    finally:
        stop_demo(process, signal.SIGTERM, 20.0)
