"""Shared fixtures: a real `pbsc demo` server in its own process."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest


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


@dataclass
class Demo:
    base: str
    """Base URL of the server."""
    output: str = ""
    """What it printed, once it has stopped."""


@contextlib.contextmanager
def running_demo(data: Path, *extra: str) -> Iterator[Demo]:
    """`start_demo` for a `with` block; on leaving it, SIGINT, and the server must stop
    cleanly (exit status 0)."""
    process, base = start_demo(data, *extra)
    demo = Demo(base)
    try:
        yield demo
    finally:
        process.send_signal(signal.SIGINT)
        demo.output = process.communicate(timeout=20)[0]
    assert process.returncode == 0, demo.output


@pytest.fixture
def http(server: str) -> Iterator[httpx.Client]:
    """A client of the module's `server` (a base URL) that deletes every session after the
    test."""
    with httpx.Client(base_url=server, timeout=10) as client:
        yield client
        for session in client.get("/api/sessions").json():
            client.delete(f"/api/sessions/{session['id']}")
