"""Shared fixtures: a real `pbsc demo` server in its own process."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx


def start_demo(data: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    """`pbsc demo --no-viewer` in a subprocess on a free 127.0.0.1 port, with its SQLite under
    `data`; (process, base URL) once it answers."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "demo", "--no-viewer", "--api-port", str(port),
         "--data", str(data), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    deadline = time.time() + 30
    while time.time() < deadline and process.poll() is None:
        try:
            httpx.get(f"{base}/api/sessions", timeout=1)
            return process, base
        except httpx.TransportError:
            time.sleep(0.1)
    process.kill()
    raise RuntimeError(f"the demo did not start: {process.communicate()[0]}")
