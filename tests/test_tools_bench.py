"""`pbsc bench --json`: every figure, as printed, from the real model (figures, not targets:
docs/live.md has the measured ones)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_prints_every_figure_including_a_live_sessions_tick():
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "bench", "--json", "--steps", "200"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    names = ("plant_step_us", "law_step_us", "interface_step_us", "loop_step_us",
             "session_step_us")  # fmt: skip
    assert all(figures[name] > 0 for name in names), figures
    # A live tick does everything a loop step does, and more (person, recording, trail).
    assert figures["session_step_us"] > figures["plant_step_us"]
    assert figures["steps"] == 200
