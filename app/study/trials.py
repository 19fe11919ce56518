"""The trials of the paper's user study (Sec. 3): what a trial is (`TrialSpec`), what it gives
(`TrialRecord`), its seed, and running one closed loop with a simulated volunteer.

Each volunteer traces the study's circle with each hand (dominant, non-dominant) in each mode
(standalone, shared, impedance): 4 loops, the first discarded, on the bundled FR3 at 1 kHz
through `app.loop.station.Station`, under the law's parameters of the trial's `TrialSpec`. A
trial ends after its loops or at the time cap (60 s simulated), then it is incomplete. Every
trial is seeded from (seed, volunteer seed, hand, mode), so its result is the same however the
trials are run (`app.study.engine`). `record_from_rows` also makes the record of a trial the
live app recorded (`app.study.database`). The `pbsc study` command is `app.study.command`.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

# the compiled period: its kernel compiles (or loads from the cache) here, once, before the workers
# that step it start
import app.loop.tick  # noqa: F401
from app.loop.conditions import HANDS
from app.loop.person import Person, PersonParams
from app.loop.samples import SAMPLE_COLUMNS, trace_from_samples
from app.loop.station import Station
from app.loop.trial import Trial
from app.study.population import VolunteerSpec
from controller.metrics import (
    MetricParams,
    TrialMetrics,
    analysed_loops,
    disagreement_series,
    loop_boundaries,
    trial_metrics,
)
from controller.params import MODES, LawParams, ParameterError
from controller.paths import Path
from robot.params import SENSORS, SensorParams

if TYPE_CHECKING:  # a type only: importing the trial model does not load MuJoCo
    from robot.robot import Robot

DEFAULT_SENSOR = "fr3"
"""The study's force sensor: a model of the FR3's external-force estimate, as the paper's
volunteers were measured through (docs/robot.md)."""
DECIMATION = 10
"""Every 10th sample (100 Hz) is kept for the figures; metrics use every sample."""
PER_SAMPLE = ("t", "x", "y", "force", "eta_h", "eta_r", "eta_s", "eta_exec", "disagreement",
              "analysed")  # fmt: skip
"""Decimated per-sample series a `TrialRecord` keeps: t (s), EE x and y (m), |f| (N), the
performances eta_h, eta_r, eta_s (as logged) and eta_exec, disagreement 100 angle(v_h, v_s) / pi (%,
NaN where either is zero), analysed (1 in the loops that count, 0 in the discarded one)."""


@dataclass(frozen=True, slots=True)
class TrialSpec:
    """One trial to run: who, which hand, which mode under which law parameters, how long, and
    its seed."""

    volunteer: str
    hand: str
    mode: str
    person: PersonParams
    seed: int
    loops: int = 4
    discard: int = 1
    time_cap: float = 60.0
    """Simulated seconds after which the trial stops, incomplete."""
    law: LawParams = field(default_factory=LawParams)
    """The law's parameters the trial's station runs with."""
    sensor: str = DEFAULT_SENSOR
    """Name of the force sensor model (`robot.params.SENSORS`), seeded from the trial's seed."""


@dataclass(frozen=True, slots=True)
class TrialRecord:
    """A finished trial: its metrics, status and decimated per-sample series."""

    volunteer: str
    hand: str
    mode: str
    status: str
    """'complete', 'time cap' (loops not done in time), 'safety: <reflex message>', or, from a
    database, the recorded status when the trial was not completed."""
    metrics: TrialMetrics
    path: dict
    """The path's JSON form (`controller.path_from_dict`)."""
    samples: dict[str, np.ndarray]
    """Decimated series, keys PER_SAMPLE."""
    duration: float
    """Simulated (or recorded) time of the whole trial, s."""

    @property
    def complete(self) -> bool:
        return self.metrics.complete and self.status == "complete"


def trial_seed(seed: int, volunteer_seed: int, hand: str, mode: str) -> int:
    """The seed of one trial, from the study's seed, the volunteer's, the hand and the mode."""
    entropy = [int(seed), int(volunteer_seed), HANDS.index(hand), MODES.index(mode)]
    return int(np.random.SeedSequence(entropy).generate_state(1, dtype=np.uint64)[0] >> 1)


def trial_sensor(name: str, seed: int) -> SensorParams:
    """The sensor model `name` of the trial of seed `seed`, its noise and drift seeded from it
    (a stream apart from the person's, who is seeded with `seed` itself)."""
    check_sensor(name)
    sensor_seed = int(np.random.SeedSequence([int(seed), 1]).generate_state(1, np.uint64)[0] >> 1)
    return SENSORS[name].replace(seed=sensor_seed)


def check_sensor(name: str) -> None:
    """Refuse a sensor that `robot.params.SENSORS` does not name, naming the choices."""
    if name not in SENSORS:
        raise ParameterError(f"sensor must be one of {', '.join(SENSORS)}, got {name!r}")


def study_specs(
    volunteers: list[VolunteerSpec],
    seed: int,
    loops: int = 4,
    time_cap: float = 60.0,
    law: LawParams | None = None,
    sensor: str = DEFAULT_SENSOR,
) -> list[TrialSpec]:
    """The protocol: each volunteer x hand x mode, one trial each, under `law` (default: the
    paper's parameters), measured through the sensor model `sensor`."""
    check_sensor(sensor)
    law = law or LawParams()
    return [
        TrialSpec(v.id, hand, mode, v.hands[hand], trial_seed(seed, v.seed, hand, mode),
                  loops=loops, time_cap=time_cap, law=law, sensor=sensor)
        for v in volunteers
        for hand in HANDS
        for mode in MODES
    ]  # fmt: skip


_THREAD = threading.local()
"""Each thread's own Robot: a Dask worker runs trials on several threads at once, and a robot
stepped by two trials at a time returns neither's data."""


def thread_robot() -> Robot:
    """This thread's Robot, made on first use and reset for every trial (loading the model is
    slow next to a trial's reset: docs/sweep.md gives both figures)."""
    robot = getattr(_THREAD, "robot", None)
    if robot is None:
        from robot.robot import Robot

        robot = _THREAD.robot = Robot()
    return robot


def run_trial(spec: TrialSpec) -> TrialRecord:
    """Run one trial closed loop and compute its record (metrics and decimated series)."""
    rows, status, station = simulate(spec)
    params = MetricParams(loops=spec.loops, discard=spec.discard,
                          input_threshold=station.params.input_threshold)  # fmt: skip
    return record_from_rows(
        spec.volunteer, spec.hand, spec.mode, status, rows, station.path, params
    )


def simulate(spec: TrialSpec) -> tuple[np.ndarray, str, Station]:
    """One trial closed loop: the volunteer's force -> Station (robot + law) at 1 kHz, until its
    loops are done, the time cap, or a safety reflex. Returns the recorded rows
    (N, len(SAMPLE_COLUMNS)), the status and the station (its path and parameters)."""
    robot = thread_robot()
    robot.set_sensor(trial_sensor(spec.sensor, spec.seed))
    station = Station(robot, spec.mode, spec.law)
    station.reset()
    person = Person(spec.person, station.path, spec.seed, station.params.dt)
    n_max = round(spec.time_cap / station.params.dt)
    rows = np.zeros((n_max, len(SAMPLE_COLUMNS)))
    trial = Trial(station, spec.loops)
    status, n = "time cap", n_max
    station.bind_person(person)
    for k in range(n_max):
        trial.step_person(person, station.t, rows[k])
        if not station.state.safety_ok:
            status, n = f"safety: {station.state.safety_message}", k + 1
            break
        if trial.done:
            status, n = "complete", k + 1
            break
    return rows[:n], status, station


def record_from_rows(
    volunteer: str,
    hand: str,
    mode: str,
    status: str,
    rows: np.ndarray,
    path: Path,
    params: MetricParams,
) -> TrialRecord:
    """Metrics of recorded rows, and the decimated series the report plots."""
    trace = trace_from_samples(rows)
    bounds = loop_boundaries(path.progress(trace.x), params.loops)
    metrics = trial_metrics(trace, path, params, bounds)
    analysed = analysed_loops(bounds, len(rows), params)[1].astype(float)
    v_h, v_s = trace.v_h[::DECIMATION], trace.v_s[::DECIMATION]
    samples = {
        "t": trace.t[::DECIMATION].copy(),
        "x": trace.x[::DECIMATION, 0].copy(),
        "y": trace.x[::DECIMATION, 1].copy(),
        "force": np.linalg.norm(trace.f[::DECIMATION], axis=1),
        "eta_h": trace.eta_h[::DECIMATION].copy(),
        "eta_r": trace.eta_r[::DECIMATION].copy(),
        "eta_s": trace.eta_s[::DECIMATION].copy(),
        "eta_exec": trace.eta_exec[::DECIMATION].copy(),
        "disagreement": disagreement_series(v_h, v_s),
        "analysed": analysed[::DECIMATION],
    }
    duration = float(trace.t[-1] - trace.t[0]) if len(rows) else 0.0
    return TrialRecord(volunteer, hand, mode, status, metrics, path.as_dict(), samples, duration)


def check_run_options(loops: int, time_cap: float) -> None:
    """Refuse a trial's loops or time cap out of range, naming the command-line option (of
    `pbsc study` and `pbsc sweep`, which both take them)."""
    if not (2 <= loops <= 100):
        raise ParameterError(f"--loops = {loops!r} is out of range [2, 100]")
    if not (1.0 <= time_cap <= 3600.0):
        raise ParameterError(f"--time-cap = {time_cap!r} is out of range [1, 3600]")
