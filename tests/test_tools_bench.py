"""`pbsc bench --json`: every figure, as printed, from the real model (figures, not targets:
docs/live.md has the measured ones), each taken in turn with the others."""

from __future__ import annotations

import json
import subprocess
import sys

from app.tools.bench import ROUNDS, Timed, medians_us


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


def test_figures_are_taken_in_turn_round_after_round():
    """`medians_us` times each figure n // ROUNDS times a round, after a tenth as many untimed,
    every figure in turn within each round, each step after its own prepare."""
    calls: list[str] = []
    figures = {
        name: Timed(lambda name=name: calls.append(name),
                    lambda name=name: calls.append(f"prepare {name}"))
        for name in ("a", "b")
    }  # fmt: skip
    medians = medians_us(figures, 200)
    per_round = 2 + 20  # the warm-up's tenth, then the timed calls
    one_round = [call for name in "ab" for call in [f"prepare {name}", name] * per_round]
    assert calls == one_round * ROUNDS
    assert set(medians) == {"a", "b"} and all(value > 0 for value in medians.values())
