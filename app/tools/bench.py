"""Time the pieces of the 1 kHz loop on this machine and print the medians.

`pbsc bench --law` prints the shared law's step time on the study circle (the law a `Station`
steps there: the compiled one, app/loop/compiled.py); `pbsc bench --json` prints one JSON
object: plant_step_us (a bare mj_step of the bundled model), law_step_us,
interface_step_us, loop_step_us (one full step: plant, sensor, law, interface),
session_step_us (one full tick of a live session: the step, the autopilot's person, the
trial's recording into a database, the statistics and the trail) and realtime_factor
(1000 / loop_step_us), all medians of the same run, its figures taken in turn (`medians_us`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from app.live.scheduler import LoopScheduler
from app.live.session import Session
from app.loop.compiled import station_law
from app.loop.station import Station
from app.recording.recorder import Recorder
from controller import LawParams
from controller.params import DT
from robot.robot import Robot

ROUNDS = 10
"""The rounds `medians_us` takes its figures in, each figure's calls in turn."""


@dataclass(frozen=True, slots=True)
class Timed:
    """One figure: `step()` timed, each call after an untimed `prepare()`."""

    step: Callable[[], object]
    prepare: Callable[[], object] = lambda: None


def medians_us(figures: Mapping[str, Timed], n: int) -> dict[str, float]:
    """The median wall time (us) of each figure's step, timed n // ROUNDS times in each of
    ROUNDS rounds, every figure in turn within a round, after a tenth as many untimed (warm-up).
    Taken in turn, the machine's speed, which drifts within minutes, weighs on every figure
    alike, so their ratios hold where their values move."""
    clock = time.perf_counter_ns
    times: dict[str, list[int]] = {name: [] for name in figures}
    calls = max(1, n // ROUNDS)
    for _ in range(ROUNDS):
        for name, timed in figures.items():
            step, prepare, kept = timed.step, timed.prepare, times[name]
            for k in range(calls + calls // 10):
                prepare()
                start = clock()
                step()
                if k >= calls // 10:
                    kept.append(clock() - start)
    return {name: statistics.median(kept) / 1000.0 for name, kept in times.items()}


def circling_push(station: Station, push: float = 8.0) -> np.ndarray:
    """A steady push along the path at the EE, and toward the path when off it (N)."""
    path, x = station.path, station.state.x
    s_near, _ = path.nearest(x)
    return push * path.tangent(s_near) + 200.0 * (path.point(s_near) - x)


def law_step(station: Station) -> Timed:
    """The shared law's step on the study circle of `station`, at its start, pushed."""
    law = station_law("shared", LawParams(), station.path)
    x, f = station.path.point(0.0), circling_push(station)
    return Timed(lambda: law.step(x, f))


def loop_step(station: Station) -> Timed:
    """One full step (plant, sensor, law, interface) of `station`, pushed along the path."""
    station.reset()
    force = [np.zeros(3)]

    def push() -> None:
        force[0] = circling_push(station)

    return Timed(lambda: station.step(force[0]), push)


def loop_step_us(n: int) -> float:
    """The median of n `loop_step`s of a new station (us)."""
    return medians_us({"loop": loop_step(Station(Robot(), "shared"))}, n)["loop"]


@contextlib.contextmanager
def session_tick() -> Iterator[Timed]:
    """One live session's tick, in a trial driven by the autopilot and recorded into a
    database in a temporary folder, stepped by the caller instead of by its loop thread."""
    with tempfile.TemporaryDirectory() as folder:
        recorder = Recorder(Path(folder) / "bench.sqlite3")
        scheduler = LoopScheduler(DT)
        session = Session("bench", "headless", Robot(), recorder, scheduler=scheduler)
        scheduler.remove(session)  # its loop thread ends: the ticks are timed here
        session.set_autopilot(True)
        session.start_trial("bench", "dominant", loops=100)
        try:
            yield Timed(lambda: session.tick(0.0))
        finally:
            session.close()
            recorder.close()


def measure(n: int) -> dict[str, float]:
    """Every figure, n calls each, taken in turn (`medians_us`); each on a robot of its own."""
    plant_robot, interface_robot = Robot(), Robot()
    model, data = plant_robot.plant.model, plant_robot.plant.data
    v = np.array([0.0, -0.05, 0.0])
    with session_tick() as tick:
        figures = medians_us(
            {
                "plant_step_us": Timed(lambda: mujoco.mj_step(model, data)),
                "law_step_us": law_step(Station(Robot(), "shared")),
                "interface_step_us": Timed(lambda: interface_robot.interface.step(v)),
                "loop_step_us": loop_step(Station(Robot(), "shared")),
                "session_step_us": tick,
            },
            n,
        )
    rounded = {name: round(value, 2) for name, value in figures.items()}
    return rounded | {"realtime_factor": round(1000.0 / figures["loop_step_us"], 1), "steps": n}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--law", action="store_true", help="only the shared law's step time")
    what.add_argument("--json", action="store_true", help="every figure as one JSON object")
    parser.add_argument(
        "--steps", type=int, default=20000, help="timed steps, at least 100 (default 20000)"
    )


def run(args: argparse.Namespace) -> int:
    if args.steps < 100:
        print(f"pbsc bench: --steps must be >= 100, got {args.steps}", file=sys.stderr)
        return 2
    if args.law:
        median = medians_us({"law": law_step(Station(Robot(), "shared"))}, args.steps)["law"]
        print(f"law_step_us (shared, circle, median of {args.steps}): {median:.2f}")
        return 0
    figures = measure(args.steps)
    if args.json:
        print(json.dumps(figures))
    else:
        for name, value in figures.items():
            print(f"{name:>20}: {value}")
    return 0
