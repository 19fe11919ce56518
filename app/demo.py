"""Start the live demo: the Viser 3-D view and GUI, the feedback page and REST, SQLite recording.

    pbsc demo                      # Viser on http://127.0.0.1:8080, REST on http://127.0.0.1:8000
    pbsc demo --data /tmp/study --max-sessions 2 --model menagerie
    pbsc demo --no-viewer          # REST, feedback page and headless sessions only

Every browser tab on the Viser server gets its own session (robot, 1 kHz loop, trial). Trials go
to DATA/pbsc.sqlite3. Ctrl-C (SIGINT) or SIGTERM stops it: sessions end (running trials
'stopped') and every recorded sample is written before exit.
"""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path

import uvicorn

from app.api import create_app
from app.recording import Recorder
from app.session import SessionManager

DB_NAME = "pbsc.sqlite3"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address both servers bind to")
    parser.add_argument("--viser-port", type=int, default=8080, help="port of the 3-D view")
    parser.add_argument("--api-port", type=int, default=8000, help="port of REST and feedback")
    parser.add_argument(
        "--data", type=Path, default=Path("data"), help=f"folder of the database {DB_NAME}"
    )
    parser.add_argument(
        "--model", default="bundled", help='FR3 model: "bundled", "menagerie" or an MJCF path'
    )
    parser.add_argument(
        "--max-sessions", type=int, default=4, help="session cap (browser tabs + headless)"
    )
    parser.add_argument(
        "--no-viewer", action="store_true", help="no Viser server: REST and feedback page only"
    )


def run(args: argparse.Namespace) -> int:
    for name in ("viser_port", "api_port"):
        port = getattr(args, name)
        if not 1 <= port <= 65535:
            print(f"--{name.replace('_', '-')} = {port} is out of range [1, 65535]")
            return 2
    if not 1 <= args.max_sessions <= 64:
        print(f"--max-sessions = {args.max_sessions} is out of range [1, 64]")
        return 2
    recorder = Recorder(args.data / DB_NAME)
    print(recorder.message)
    manager = SessionManager(args.max_sessions, recorder, model=args.model)
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(manager, recorder), host=args.host, port=args.api_port,
            log_level="warning", ws_ping_interval=5.0, ws_ping_timeout=5.0,
            timeout_graceful_shutdown=2,
        )
    )  # fmt: skip
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    api_thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    api_thread.start()
    while not server.started and api_thread.is_alive():
        api_thread.join(timeout=0.05)
    viewer = None
    status = 0
    if not server.started:
        print(f"cannot serve on {args.host}:{args.api_port} (port in use?)")
        status = 1
    else:
        api_url = f"http://{args.host}:{args.api_port}"
        if not args.no_viewer:
            # Imported here: `--no-viewer` runs without loading Viser.
            from app.viewer import Viewer

            viewer = Viewer(manager, args.host, args.viser_port, f"{api_url}/feedback")
            viewer.start()
            print(f"3-D view and GUI:          http://{args.host}:{args.viser_port}")
        print(f"feedback page and REST:    {api_url}  (API docs: {api_url}/docs)")
        print("Ctrl-C stops.", flush=True)
        while not stop.is_set() and api_thread.is_alive():
            stop.wait(0.5)
    if viewer is not None:
        viewer.stop()
    manager.close_all()
    server.should_exit = True
    api_thread.join(timeout=5.0)
    recorder.close()
    print("stopped; recordings written.", flush=True)
    return status
