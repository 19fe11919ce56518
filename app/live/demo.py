"""Start the live demo: the Viser 3-D view and GUI, the feedback page and REST, SQLite recording.

    pbsc demo                      # Viser on http://127.0.0.1:8080, REST on http://127.0.0.1:8000
    pbsc demo --data /tmp/study --max-sessions 2 --model menagerie
    pbsc demo --no-viewer          # REST, feedback page and headless sessions only
    pbsc demo --host 0.0.0.0       # reachable from other machines: a token is generated

Bound to another address than loopback, the REST API, the feedback WebSocket and the feedback
page require an access token (`--token`, or one generated and printed), given as
`Authorization: Bearer TOKEN` or `?token=TOKEN`; `--token` on loopback requires it there too.

Every browser tab on the Viser server gets its own session (robot, 1 kHz loop, trial). The sessions
and their loop run in processes of their own (app.live.transport.loop_process; by default
SESSIONS_PER_LOOP in each, stepped from one wake-up: `--sessions-per-loop`), which share no
interpreter with the servers here. Trials go to
DATA/pbsc.sqlite3. Ctrl-C (SIGINT) or SIGTERM stops it: sessions end (running trials 'stopped') and
every recorded sample is written before exit.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import os
import secrets
import signal
import socket
import sys
import threading
from pathlib import Path
from typing import Any
from urllib.parse import quote

import uvicorn

# the compiled period and the periods' run: their kernels compile (or load from the cache)
# here, once, before the loop processes that step them start
import app.live.periods  # noqa: F401
from app.live.protocol.registry import Study
from app.live.rest.app import create_app
from app.live.rest.feedback import WS_MAX_BYTES
from app.live.scheduler import format_cpus, keep_to_cpus, parse_cpus
from app.live.transport.loop_process import LoopConfig
from app.live.transport.proxies import LoopProcesses, LoopRefused, RemoteManager
from app.recording.bulk import compile_now
from robot.model import ModelError
from robot.robot import Robot

DB_NAME = "pbsc.sqlite3"
VISER_PORT = 8080
"""--viser-port's default (its option's default is None, to tell it from one given)."""
MAX_SESSIONS = 4
"""--max-sessions's default with the simulated FR3 (with a robot: 1, the one arm)."""
SESSIONS_PER_LOOP = 4
"""--sessions-per-loop's default: the sessions a loop process steps from one wake-up (chosen from
the soaks of docs/live.md, "Four sessions per loop process")."""


SHARED_OPTIONS: dict[str, dict[str, Any]] = {
    "--model": {
        "default": "bundled", "help": 'FR3 model: "bundled", "menagerie" or an MJCF path',
    },
    "--sessions-per-loop": {
        "type": int, "metavar": "N",
        "help": "sessions each loop process steps from one wake-up per 1 ms period, at most; "
        f"the session cap shared out over as few processes as that allows (default "
        f"{SESSIONS_PER_LOOP}; with --robot franka or franky-sim 1: the arm's one session in "
        "its one process)",
    },
    "--loop-cpus": {
        "metavar": "CPUS",
        "help": "keep these CPUs (e.g. 1, 2,3 or 2-3) for the loop processes, and run the "
        "servers and the recording writers on the others (default: any CPU; docs/live.md)",
    },
}  # fmt: skip
"""The options a command that starts `pbsc demo` (`pbsc soak`) takes and passes on: keyword
arguments of `add_argument`, defined here once."""


def add_shared_option(parser: argparse.ArgumentParser, flag: str, **changes: Any) -> None:
    """Add `flag` of SHARED_OPTIONS to `parser`; `changes` replace its keyword arguments (a
    help worded for the command that passes it on)."""
    parser.add_argument(flag, **{**SHARED_OPTIONS[flag], **changes})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--host", default="127.0.0.1",
        help="address both servers bind to; off loopback a token is required",
    )  # fmt: skip
    parser.add_argument(
        "--viser-port", type=int, metavar="VISER_PORT",
        help="port of the 3-D view, 1-65535; one in use is refused (default: 8080)",
    )  # fmt: skip
    parser.add_argument(
        "--api-port", type=int, default=8000,
        help="port of REST and the feedback page, 1-65535; one in use is refused",
    )  # fmt: skip
    parser.add_argument(
        "--data", type=Path, default=Path("data"), help=f"folder of the database {DB_NAME}"
    )
    add_shared_option(parser, "--model")
    parser.add_argument(
        "--max-sessions", type=int, metavar="N",
        help="session cap (tabs + headless), 1-64 (default 4; 1, the only one, with a robot)",
    )  # fmt: skip
    add_shared_option(parser, "--sessions-per-loop")
    add_shared_option(parser, "--loop-cpus")
    parser.add_argument(
        "--robot", choices=("sim", "franka", "franky-sim"), default="sim",
        help="sim: a simulated FR3 per session (default); franka: one real FR3; franky-sim: one "
        "FR3 of franky-sim, started fresh here and stopped with the demo (docs/franka.md)",
    )  # fmt: skip
    parser.add_argument("--robot-ip", metavar="IP", help="the FR3's FCI address (--robot franka)")
    parser.add_argument(
        "--franka-params", type=Path, metavar="FILE",
        help="JSON of robot.params.FrankaParams fields (--robot franka; with --robot franky-sim, "
        "over the settings it needs)",
    )  # fmt: skip
    parser.add_argument(
        "--no-viewer", action="store_true", help="no Viser server: REST and feedback page only"
    )
    parser.add_argument(
        "--token",
        help="access token of REST, the WebSocket and the feedback page, required whenever "
        "given (default: none on loopback; off it one is generated and printed)",
    )


def is_loopback(host: str) -> bool:
    """Whether `host` is only reachable from this machine (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name
        return False


def access(host: str, token: str | None) -> tuple[str | None, list[str]]:
    """The token the servers on `host` require given `--token token` (None: no token), and the
    lines to print about it. On loopback only an explicit token is required; on any other
    address one always is, generated (`secrets.token_urlsafe`) and printed if not given, and a
    warning says what is exposed."""
    lines = []
    generated = False
    if not is_loopback(host):
        lines.append(
            f"WARNING: bound to {host}, so reachable from other machines. REST, the feedback "
            "WebSocket and the feedback page require the access token; the 3-D view (Viser), "
            "unless --no-viewer, has no access control and its GUI shows the token in its "
            "feedback link."
        )
        if token is None:
            token = secrets.token_urlsafe(24)
            generated = True
    if token is not None:
        shown = token if generated else "the one given with --token"
        lines.append(
            f"access token: {shown}  (send `Authorization: Bearer TOKEN` or add ?token=TOKEN)"
        )
    return token, lines


def split_cpus(text: str) -> tuple[frozenset[int], frozenset[int]]:
    """`--loop-cpus text`: (the loops' CPUs, the servers': the others this process may run on);
    ValueError naming what is wrong."""
    cpus = parse_cpus(text)
    allowed = frozenset(os.sched_getaffinity(0))
    where = f"this process may run on {format_cpus(allowed)}"
    if not cpus <= allowed:
        raise ValueError(f"{text!r}: CPU {format_cpus(cpus - allowed)} is not one {where}")
    if cpus == allowed:
        raise ValueError(f"{text!r} leaves no CPU for the servers ({where})")
    return cpus, allowed - cpus


def _refuse(message: str) -> int:
    """An argument error: said on stderr, exit status 2 (as argparse's own)."""
    print(f"pbsc demo: {message}", file=sys.stderr)
    return 2


def port_taken(host: str, port: int, flag: str) -> str | None:
    """Why a server cannot listen on `host`:`port` (None: it can), found by binding a socket
    there as uvicorn and Viser do (SO_REUSEADDR: a port of a closed connection in TIME_WAIT is
    free to them), and closing it again: a port in use names `flag`, which moves it."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind((host, port))
    except OSError as error:
        if error.errno == errno.EADDRINUSE:
            return f"port {port} is in use ({flag} moves it)"
        if error.errno == errno.EACCES:
            return f"port {port}: not allowed to listen on it ({flag} moves it)"
        return f"--host {host}: cannot listen there ({error.strerror or error})"
    return None


def _bound_url(server: uvicorn.Server, host: str) -> str:
    """The URL of the address uvicorn's first socket actually bound (host as given)."""
    port = server.servers[0].sockets[0].getsockname()[1]
    return f"http://{host}:{port}"


def run(args: argparse.Namespace) -> int:
    for name in ("viser_port", "api_port"):
        port = getattr(args, name)
        if port is not None and not 1 <= port <= 65535:
            return _refuse(f"--{name.replace('_', '-')} = {port} is out of range [1, 65535]")
    if args.no_viewer and args.viser_port is not None:
        return _refuse("--viser-port is the 3-D view's port: --no-viewer has none")
    if args.viser_port is None:
        args.viser_port = VISER_PORT
    if args.robot == "sim":
        for flag, value in (("--robot-ip", args.robot_ip), ("--franka-params", args.franka_params)):
            if value is not None:
                return _refuse(f"{flag} is for --robot franka or franky-sim, not the simulated FR3")
        args.max_sessions = MAX_SESSIONS if args.max_sessions is None else args.max_sessions
    elif args.max_sessions not in (None, 1):
        return _refuse(f"--max-sessions = {args.max_sessions}: --robot {args.robot} is one arm")
    else:
        args.max_sessions = 1
    if not 1 <= args.max_sessions <= 64:
        return _refuse(f"--max-sessions = {args.max_sessions} is out of range [1, 64]")
    if args.token is not None and not args.token.strip():
        return _refuse("--token is empty")
    if args.data.exists() and not args.data.is_dir():  # else the demo runs, not recording
        return _refuse(f"--data {args.data} is not a folder")
    try:
        Robot(model=args.model)  # checked once here, not when the first tab connects
    except ModelError as error:
        return _refuse(f"--model {args.model}: {error}")
    ports = [("--api-port", args.api_port)]
    if not args.no_viewer:
        if args.viser_port == args.api_port:
            return _refuse(f"--viser-port and --api-port are both {args.api_port}: give two ports")
        ports.append(("--viser-port", args.viser_port))
    for flag, port in ports:  # checked before anything starts: a busy port is no traceback
        taken = port_taken(args.host, port, flag)
        if taken is not None:
            return _refuse(taken)
    robot_ip = None
    if args.robot == "franka":
        if not args.robot_ip:
            return _refuse("--robot franka needs --robot-ip IP (the arm's FCI address)")
        from robot.frankysim import INSTALL, installed

        if not installed("pylibfranka"):
            return _refuse(f"--robot franka: pylibfranka is not installed: {INSTALL}")
        robot_ip = args.robot_ip
    elif args.robot == "franky-sim":
        from robot.frankysim import FrankySim, FrankySimError  # only this robot needs it

        if args.robot_ip:
            return _refuse("--robot-ip is for --robot franka (franky-sim is started here)")
        try:
            sim = FrankySim.start(args.franka_params)  # stopped at exit, or if this dies
        except FrankySimError as error:
            return _refuse(f"--robot franky-sim: {error}")
        print(sim.summary, flush=True)
        robot_ip, args.franka_params = sim.host, sim.params_file
    per_loop = args.sessions_per_loop
    if per_loop is None:
        per_loop = min(SESSIONS_PER_LOOP, args.max_sessions)
    elif not 1 <= per_loop <= args.max_sessions:
        return _refuse(
            f"--sessions-per-loop = {per_loop} is out of range [1, {args.max_sessions}] "
            "(the session cap; 1 with a robot)"
        )
    loop_cpus = None
    if args.loop_cpus is not None:
        try:
            loop_cpus, server_cpus = split_cpus(args.loop_cpus)
        except ValueError as error:
            return _refuse(f"--loop-cpus {error}")
        keep_to_cpus(server_cpus)  # the loop processes start here, then move to theirs
    token, access_lines = access(args.host, args.token)
    config = LoopConfig(
        args.max_sessions, args.model, args.data / DB_NAME, robot_ip, args.franka_params,
        cpus=loop_cpus,
    )  # fmt: skip
    try:
        loops = LoopProcesses(config, per_loop)
    except LoopRefused as error:
        return _refuse(str(error))
    recorder = loops.recorder
    print(recorder.message)
    compile_now()  # the downloads' read of a trial's samples, before a first download waits
    manager = RemoteManager(loops, args.max_sessions, args.model)
    study = Study(recorder)
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(manager, recorder, token, study), host=args.host, port=args.api_port,
            log_level="warning", ws_ping_interval=5.0, ws_ping_timeout=5.0,
            ws_max_size=WS_MAX_BYTES, ws_per_message_deflate=False, timeout_graceful_shutdown=2,
        )
    )  # fmt: skip
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    api_url = f"http://{args.host}:{args.api_port}"
    feedback_url = f"{api_url}/feedback"
    if token is not None:
        feedback_url += f"?token={quote(token, safe='')}"
    viewer = None
    if not args.no_viewer:
        # Imported here: `--no-viewer` runs without loading Viser. Started before REST, so that
        # everything is loaded before the first session freezes the heap
        # (app.live.scheduler.tune_interpreter).
        from app.live.view.viewer import Viewer

        viewer = Viewer(manager, args.host, args.viser_port, feedback_url, study)
        viewer.start()
    api_thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    api_thread.start()
    while not server.started and api_thread.is_alive():
        api_thread.join(timeout=0.05)
    status = 0
    if not server.started:
        print(f"pbsc demo: cannot serve on {args.host}:{args.api_port} (taken since it was "
              "checked? --api-port moves it)", file=sys.stderr)  # fmt: skip
        status = 1
    else:
        if viewer is not None:
            print(f"3-D view and GUI:          {viewer.url}")
            print(f"arm drawn from:            {viewer.look.drawn}")
        api_url = _bound_url(server, args.host)
        print(f"feedback page and REST:    {api_url}  (API docs: {api_url}/docs)")
        for line in access_lines:
            print(line)
        print("Ctrl-C stops.", flush=True)
        while not stop.is_set() and api_thread.is_alive():
            stop.wait(0.5)
    if viewer is not None:
        viewer.stop()
    manager.close_all()
    server.should_exit = True
    api_thread.join(timeout=5.0)
    study.close()
    loops.shutdown()
    print("stopped; recordings written.", flush=True)
    return status
