"""Soak the live app: concurrent sessions driven by simulated volunteers for minutes, then check
the loops' timing and every recorded sample.

    pbsc soak                                    # 4 sessions for 10 minutes
    pbsc soak --sessions 2 --minutes 0.5 --json  # a short run; the report as JSON
    pbsc soak --viser-tabs 4                     # every session a real Viser tab (Chromium)
    pbsc soak --unwatched                        # no Viser and no feedback stream: nobody watching

It starts `pbsc demo` in a subprocess on free 127.0.0.1 ports, with its database in a fresh
folder, and creates the sessions over REST with the autopilot on; once all exist, each is reset
(its loop statistics start from zero there). Each session is kept in a trial (a new one as soon
as the last has ended, cycling the modes and hands) and its feedback WebSocket is consumed
throughout, as the study's screen would (with `--unwatched`, not: the demo then runs without
Viser and no page reads a session, so its CPU is what the sessions cost with nobody watching,
the servers answering REST alone). At the end the running trials are stopped, the server
is stopped (SIGTERM: every sample is written) and the database is read.

Per session it reports, over the run, the real-time factor (steps run x dt / wall time; target
>= 0.99), the step lateness (p50, p99, peak in ms; p99 target < 0.5 ms), overruns and dropped
steps, the trials ended, and the feedback stream's rate and longest gap; then, on every recorded
sample: |v_s| <= v_max (its trial's parameter, m/s), every joint within the model's limits
(rad), no NaN or infinity; and the time of a few downloads of one trial's samples.parquet made
at the end of the run, every session still recording. Exit status 0 when every target and
invariant holds, 1 otherwise, 2 for bad arguments. See docs/soak.md.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from websockets.asyncio.client import connect

from app.live.demo import DB_NAME, SESSIONS_PER_LOOP, add_shared_option, split_cpus
from app.loop.conditions import HANDS
from app.recording.reader import Reader
from app.tools.bench import loop_step_us
from app.tools.harness import DemoNotStarted, DemoOptions, DemoProcess, start_demo, stop_demo
from controller.errors import PbscError
from controller.params import DT, MODES
from robot.model import ModelError, resolve_model

RTF_TARGET = 0.99
"""Smallest acceptable real-time factor of a session over the run."""
LATE_P99_TARGET_MS = 0.5
"""p99 step lateness (ms) a session must stay under (the loop processes' target; docs/soak.md)."""
V_TOL = 1e-9
"""Tolerance (m/s) on |v_s| <= v_max: rounding of the law's saturation."""
Q_TOL = 1e-9
"""Tolerance (rad) on the joint limits."""
POLL_PERIOD = 0.5
"""Wall time (s) between two reads of a session's state by its trial driver."""
TRIAL_TIMEOUT = 120.0
"""Wall time (s) after which a trial that has not ended by itself is stopped (and counted)."""
START_TIMEOUT = 60.0
"""Wall time (s) allowed for the server, and the Viser tabs' sessions, to come up."""
BROWSER_NICE = 10
"""Nice value the Viser tabs' Chromium runs at, without the capability to lower it (Chromium
run as root raises its own threads to nice -8). The tabs stand in for the participants' own
machines; sharing the server's cores, they are to yield them to the servers. Where the kernel
schedules by autogroup, as this VM's does, that holds only within Chromium's own autogroup,
not against the servers' (docs/soak.md, "The tabs' autogroup"). (The loops run real-time,
ahead of both either way.)"""
STOP_TIMEOUT = 30.0
"""Wall time (s) allowed for the server to write everything and exit after SIGTERM."""
BENCH_STEPS = 5000
"""Steps `pbsc bench`'s loop_step_us is timed over, before the server starts and after it
stopped (the CPU a session's period costs is given in those steps)."""
EXPORTS = 5
"""Downloads of the longest completed trial's samples.parquet at the end of the run, while
every session is still in a trial (each timed)."""


class SoakError(PbscError, RuntimeError):
    """The soak could not run (the server did not start, a request failed); says why."""


class Refused(SoakError):
    """The server answered a request with an error status (`status`)."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


@dataclass
class SampleCheck:
    """The invariants over recorded samples (one trial's, or all of a session's trials)."""

    samples: int = 0
    """Samples checked."""
    v_s_max: float = 0.0
    """Largest |v_s| (m/s)."""
    v_s_over: int = 0
    """Samples with |v_s| > v_max + V_TOL."""
    q_margin: float = math.inf
    """Smallest distance of a joint inside its limits (rad; negative beyond them)."""
    q_outside: int = 0
    """Samples with a joint beyond its limits by more than Q_TOL."""
    nonfinite: int = 0
    """Samples with a NaN (SQLite stores it as NULL) or an infinity in any column."""

    @property
    def ok(self) -> bool:
        return self.v_s_over == 0 and self.q_outside == 0 and self.nonfinite == 0

    def merge(self, other: SampleCheck) -> None:
        self.samples += other.samples
        self.v_s_max = max(self.v_s_max, other.v_s_max)
        self.v_s_over += other.v_s_over
        self.q_margin = min(self.q_margin, other.q_margin)
        self.q_outside += other.q_outside
        self.nonfinite += other.nonfinite


def check_samples(db_path: Path, lower: np.ndarray, upper: np.ndarray) -> dict[str, SampleCheck]:
    """Check every recorded sample of the database at `db_path` against |v_s| <= v_max (each
    trial's own v_max, m/s), lower <= q <= upper (rad, (7,)) and finiteness; by session id."""
    by_session: dict[str, SampleCheck] = {}
    with Reader(db_path) as db:
        for trial in db.sample_bounds(lower, upper, V_TOL, Q_TOL):
            check = SampleCheck(
                samples=trial.samples,
                v_s_max=trial.v_s_max,
                v_s_over=trial.v_s_over,
                q_margin=trial.q_margin,
                q_outside=trial.q_outside,
                nonfinite=trial.nonfinite,
            )
            by_session.setdefault(trial.session_id, SampleCheck()).merge(check)
    return by_session


# The run --------------------------------------------------------------------------------------


@dataclass
class SessionRun:
    """What the soak saw of one session while it ran."""

    id: str
    kind: str
    first: int
    """Index of its first trial's mode in MODES (sessions start in different modes)."""
    start: dict[str, Any] = field(default_factory=dict)
    end: dict[str, Any] = field(default_factory=dict)
    """Its state at the start and the end of the run (REST)."""
    trials: Counter = field(default_factory=Counter)
    """Trials ended during the run, by status ("timed out": stopped after TRIAL_TIMEOUT)."""
    messages: int = 0
    """Feedback `state` messages received."""
    gap_max: float = 0.0
    """Longest wall time between two feedback messages (s)."""


class Client:
    """Blocking JSON REST calls to the server at `base` (run in worker threads)."""

    def __init__(self, base: str) -> None:
        self.base = base

    def call(self, method: str, path: str, body: dict | None = None) -> Any:
        text = self.read(method, path, body)
        return json.loads(text) if text else None

    def read(self, method: str, path: str, body: dict | None = None) -> bytes:
        """The response's body as it came."""
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(
            self.base + path, data, method=method, headers={"Content-Type": "application/json"}
        )
        try:
            with urllib.request.urlopen(request, timeout=10.0) as response:
                text = response.read()
        except urllib.error.HTTPError as error:
            raise Refused(
                f"{method} {path}: {error.code} {error.read().decode()}", error.code
            ) from None
        except OSError as error:
            raise SoakError(f"{method} {path}: {error}") from None
        return text

    async def acall(self, method: str, path: str, body: dict | None = None) -> Any:
        return await asyncio.to_thread(self.call, method, path, body)


def _start_server(options: DemoOptions) -> DemoProcess:
    """`pbsc demo` with `options` (its data folder given; with Viser) in a subprocess on free
    ports, output to server.log in the data folder; once REST answers."""
    assert options.data is not None
    with open(options.data / "server.log", "w") as log:
        try:
            return start_demo(options, log, START_TIMEOUT)
        except DemoNotStarted as error:
            raise SoakError(
                f"the demo did not start (status {error.status}); {_log_tail(options.data)}"
            ) from None


def _log_tail(data: Path, lines: int = 15) -> str:
    """The end of the server's log, for an error message (a temporary `data` folder goes)."""
    text = (data / "server.log").read_text(errors="replace").rstrip().splitlines()[-lines:]
    return "the end of its log:\n" + "\n".join("    " + line for line in text)


async def _drive_trials(client: Client, run: SessionRun, index: int, stop_at: float) -> None:
    """Keep the session in a trial until stop_at (monotonic s): the next mode and hand as each
    trial ends; the last one is left running (stopped after the run)."""
    base = f"/api/sessions/{run.id}"
    k = run.first
    while time.monotonic() < stop_at:
        await client.acall("POST", f"{base}/mode", {"mode": MODES[k % len(MODES)]})
        await client.acall(
            "POST", f"{base}/trial",
            {"action": "start", "volunteer_id": f"soak-{index}", "hand": HANDS[k % len(HANDS)]},
        )  # fmt: skip
        started = time.monotonic()
        while time.monotonic() < stop_at:
            await asyncio.sleep(POLL_PERIOD)
            state = await client.acall("GET", f"{base}/state")
            if state["trial_status"] != "running":
                run.trials[state["trial_status"]] += 1
                break
            if time.monotonic() - started > TRIAL_TIMEOUT:
                await client.acall("POST", f"{base}/trial", {"action": "stop"})
                run.trials["timed out"] += 1
                break
        k += 1


async def _consume_feedback(url: str, run: SessionRun) -> None:
    """Read the session's feedback WebSocket until cancelled, counting state messages."""
    async with connect(url, max_size=None) as ws:
        hello = json.loads(await ws.recv())
        if hello.get("type") != "hello":
            raise SoakError(f"feedback of {run.id}: expected hello, got {hello}")
        last = time.monotonic()
        async for text in ws:
            now = time.monotonic()
            if json.loads(text).get("type") == "state":
                run.messages += 1
                run.gap_max = max(run.gap_max, now - last)
                last = now


async def _open_viser_tabs(viser_url: str, client: Client, tabs: int, folder: Path):
    """`tabs` Chromium tabs on the Viser server (software WebGL, at nice BROWSER_NICE through a
    launcher written in `folder`), each with its session; (browser handle, their session
    ids)."""
    from playwright.async_api import async_playwright

    launcher = folder / "chromium"
    launcher.write_text(
        "#!/bin/sh\nexec setpriv --bounding-set -sys_nice --inh-caps -sys_nice "
        f'nice -n {BROWSER_NICE} /usr/bin/chromium "$@"\n'
    )
    launcher.chmod(0o755)
    playwright = await async_playwright().start()
    browser = await playwright.chromium.launch(
        executable_path=str(launcher),
        args=["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
              "--enable-unsafe-swiftshader", "--no-first-run",
              # every tab draws as a visible one would, none throttled as in the background
              "--disable-renderer-backgrounding", "--disable-background-timer-throttling",
              "--disable-backgrounding-occluded-windows"],
    )  # fmt: skip
    for _ in range(tabs):
        page = await browser.new_page(viewport={"width": 1280, "height": 800})
        await page.goto(viser_url)
    deadline = time.monotonic() + START_TIMEOUT
    while time.monotonic() < deadline:
        viewers = [s for s in await client.acall("GET", "/api/sessions") if s["kind"] == "viewer"]
        if len(viewers) == tabs:
            return (playwright, browser), [viewer["id"] for viewer in viewers]
        await asyncio.sleep(0.5)
    await browser.close()
    await playwright.stop()
    raise SoakError(f"{tabs} Viser tabs at {viser_url} got {len(viewers)} sessions")


async def _soak(
    client: Client,
    viser_url: str | None,
    sessions: int,
    seconds: float,
    viser_tabs: int,
    data: Path,
    cpu_parts: Callable[[], dict[str, float]],
) -> tuple[list[SessionRun], float, dict[str, Any], dict[str, float]]:
    """Create the sessions (the first `viser_tabs` Viser tabs), drive them for `seconds`, time
    the exports (`_time_exports`), stop their trials; (runs, wall s, exports, the demo's CPU
    while they were driven: `cpu_parts`' CPU s per wall s, by part). Their feedback streams
    are read unless `viser_url` is None (`--unwatched`: a demo without Viser)."""
    runs: list[SessionRun] = []
    browser = None
    if viser_tabs:
        assert viser_url is not None
        browser, tab_ids = await _open_viser_tabs(viser_url, client, viser_tabs, data)
        runs += [SessionRun(tab_id, "viewer", i % len(MODES)) for i, tab_id in enumerate(tab_ids)]
    for i in range(len(runs), sessions):
        state = await client.acall("POST", "/api/sessions", {"autopilot": True})
        runs.append(SessionRun(state["id"], "headless", i % len(MODES)))
    ws_base = client.base.replace("http://", "ws://")
    for run in runs:
        # The reset starts the loop statistics afresh, after every session's creation.
        await client.acall("POST", f"/api/sessions/{run.id}/autopilot", {"on": True})
        await client.acall("POST", f"/api/sessions/{run.id}/reset")
    readers = [
        asyncio.create_task(_consume_feedback(f"{ws_base}/ws/sessions/{run.id}", run))
        for run in runs
        if viser_url is not None
    ]
    drivers: asyncio.Future[Any] | None = None
    try:
        for run in runs:
            run.start = await client.acall("GET", f"/api/sessions/{run.id}/state")
        started, cpu_start = time.monotonic(), cpu_parts()
        stop_at = started + seconds
        drivers = asyncio.gather(
            *(_drive_trials(client, run, i, stop_at) for i, run in enumerate(runs))
        )
        watched: set[asyncio.Future[Any]] = {drivers, *readers}
        await asyncio.wait(watched, return_when=asyncio.FIRST_COMPLETED)
        for run, reader in zip(runs, readers, strict=False):  # no readers: unwatched
            if reader.done():
                drivers.cancel()
                await asyncio.gather(drivers, return_exceptions=True)
                error = reader.exception()
                why = f": {error!r}" if error is not None else ""
                raise SoakError(f"the feedback stream of {run.id} ended during the run{why}")
        await drivers
        driven, cpu_end = time.monotonic() - started, cpu_parts()
        cpu = {part: (cpu_end[part] - cpu_start[part]) / driven for part in cpu_end}
        for run in runs:
            run.end = await client.acall("GET", f"/api/sessions/{run.id}/state")
        wall = time.monotonic() - started
        exports = await _time_exports(client)
        for run in runs:
            if run.end["trial_status"] == "running":
                try:
                    await client.acall("POST", f"/api/sessions/{run.id}/trial", {"action": "stop"})
                except Refused as error:  # 409: it completed since its state was read
                    if error.status != 409:
                        raise
    finally:  # every task ended and its outcome taken, also when the run is cancelled (Ctrl-C)
        tasks: list[asyncio.Future[Any]] = [*readers, *([drivers] if drivers else [])]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if browser is not None:
            playwright, chromium = browser
            await chromium.close()
            await playwright.stop()
    return runs, wall, exports, cpu


async def _time_exports(client: Client) -> dict[str, Any]:
    """EXPORTS downloads of the longest completed trial's samples.parquet, one after another,
    while the sessions record: its rows and each download's wall time (s); {} if no trial has
    completed."""
    done = [t for t in await client.acall("GET", "/api/trials") if t["status"] == "completed"]
    if not done:
        return {}
    trial = max(done, key=lambda t: t["samples_taken"])
    path = f"/api/trials/{trial['id']}/samples.parquet"
    seconds = []
    for _ in range(EXPORTS):
        start = time.perf_counter()
        await asyncio.to_thread(client.read, "GET", path)
        seconds.append(time.perf_counter() - start)
    return {"trial_rows": trial["samples_taken"], "parquet_s": seconds}


# The report -----------------------------------------------------------------------------------


def _children(pid: int) -> list[int]:
    """The live child processes of `pid`."""
    return [
        int(child)
        for task in Path(f"/proc/{pid}/task").iterdir()
        for child in (task / "children").read_text().split()
    ]


def _is_loop_process(pid: int) -> bool:
    """Whether `pid` is a loop process (spawned by multiprocessing; the server's other child is
    multiprocessing's resource tracker)."""
    return b"multiprocessing.spawn" in Path(f"/proc/{pid}/cmdline").read_bytes()


def _cpu_ticks(pid: int) -> float:
    """User + system CPU time (s) used so far by process `pid` and its live descendants."""
    return _own_cpu_seconds(pid) + sum(_cpu_ticks(child) for child in _children(pid))


def _cpu_parts(pid: int) -> dict[str, float]:
    """User + system CPU time (s) used so far by the demo `pid`'s live process tree, by part:
    `servers`, its own process with its other children (multiprocessing's resource tracker);
    `loops`, its loop processes; `writers`, their recording writers."""
    parts = {"servers": _own_cpu_seconds(pid), "loops": 0.0, "writers": 0.0}
    for child in _children(pid):
        if _is_loop_process(child):
            parts["loops"] += _own_cpu_seconds(child)
            parts["writers"] += sum(_cpu_ticks(writer) for writer in _children(child))
        else:
            parts["servers"] += _cpu_ticks(child)
    return parts


def _own_cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def session_report(
    run: SessionRun, check: SampleCheck, wall: float, watched: bool = True
) -> dict[str, Any]:
    """One session's figures and the targets or invariants it failed (messages); its feedback
    stream's figures None when it was not `watched` (`--unwatched`)."""
    start, end = run.start, run.end
    dt = end["params"]["dt"]
    span = end["wall_time"] - start["wall_time"]
    rtf = (end["steps"] - start["steps"]) * dt / span if span > 0 else 0.0
    failures = []
    if rtf < RTF_TARGET:
        failures.append(f"rtf {rtf:.3f} < {RTF_TARGET}")
    # late_p99_ms is the upper edge of its 0.1 ms histogram bin, so the p99 itself lies below
    # it: 0.5 says p99 in [0.4, 0.5) ms, under a 0.5 ms target; 0.6 says it may not be.
    if end["late_p99_ms"] > LATE_P99_TARGET_MS + 1e-9:
        failures.append(
            f"p99 step lateness up to {end['late_p99_ms']:.1f} ms, not < {LATE_P99_TARGET_MS} ms"
        )
    if check.samples == 0:
        failures.append("no recorded sample to check")
    if check.v_s_over:
        failures.append(f"{check.v_s_over} samples with |v_s| > v_max")
    if check.q_outside:
        failures.append(f"{check.q_outside} samples with a joint beyond its limits")
    if check.nonfinite:
        failures.append(f"{check.nonfinite} samples with NaN or infinity")
    if watched and run.messages == 0:
        failures.append("no feedback message received")
    return {
        "id": run.id,
        "kind": run.kind,
        "rtf": rtf,
        "late_p50_ms": end["late_p50_ms"],
        "late_p99_ms": end["late_p99_ms"],
        "late_peak_ms": end["late_peak_ms"],
        "overruns": end["overruns"],
        "dropped": end["dropped"],
        "steps": end["steps"] - start["steps"],
        "trials": dict(run.trials),
        "feedback_hz": run.messages / wall if watched else None,
        "feedback_gap_max_ms": 1e3 * run.gap_max if watched else None,
        **asdict(check),
        "q_margin": check.q_margin if check.samples else None,
        "ok": not failures,
        "failures": failures,
    }


def format_table(report: dict[str, Any]) -> str:
    """The report as a text table, one row per session, then the verdict."""
    header = (
        f"{'session':<9}{'kind':<9}{'rtf':>6}{'p50ms':>7}{'p99ms':>7}{'peakms':>8}{'overrun':>8}"
        f"{'drop':>6}{'trials':>7}{'wsHz':>6}{'gapms':>7}{'samples':>9}{'|vs|max':>8}"
        f"{'qmargin':>8}{'nonfin':>7}  ok"
    )
    watched = "unwatched" if report["unwatched"] else f"{report['viser_tabs']} Viser tabs"
    lines = [
        f"soak: {len(report['sessions'])} sessions ({watched}) in "
        f"{report['loop_processes']} loop processes (CPUs {report['loop_cpus'] or 'any'}), "
        f"{report['seconds']:.0f} s; load average "
        f"{report['load_start'][0]:.2f} -> {report['load_end'][0]:.2f} (1 min); server CPU "
        f"{report['server_cpu']:.2f} cores, machine busy {100 * report['machine_busy']:.0f}%",
        f"CPU per session and period {report['session_period_cpu_us']:.0f} us ("
        + ", ".join(
            f"{part} {us:.0f}" for part, us in report["session_period_cpu_parts_us"].items()
        )
        + f"), {report['session_period_cpu_steps']:.2f} x loop_step_us "
        f"({report['loop_step_us']:.1f} us, pbsc bench in this run)",
        header,
    ]
    for s in report["sessions"]:
        hz, gap = s["feedback_hz"], s["feedback_gap_max_ms"]  # None: unwatched
        lines.append(
            f"{s['id']:<9}{s['kind']:<9}{s['rtf']:>6.3f}{s['late_p50_ms']:>7.1f}"
            f"{s['late_p99_ms']:>7.1f}{s['late_peak_ms']:>8.1f}{s['overruns']:>8}{s['dropped']:>6}"
            f"{sum(s['trials'].values()):>7}{'-' if hz is None else f'{hz:.1f}':>6}"
            f"{'-' if gap is None else f'{gap:.0f}':>7}{s['samples']:>9}{s['v_s_max']:>8.4f}"
            f"{s['q_margin'] if s['samples'] else math.nan:>8.3f}{s['nonfinite']:>7}"
            f"  {'yes' if s['ok'] else 'NO'}"
        )
    lines.append(
        f"targets: rtf >= {RTF_TARGET:g}, p99 < {LATE_P99_TARGET_MS:g} ms (p99ms: its bin's "
        "upper edge); "
        "invariants: |v_s| <= v_max, q in limits, finite"
    )
    exports = report["exports"]
    if exports:
        times = ", ".join(f"{t:.2f}" for t in exports["parquet_s"])
        lines.append(f"samples.parquet of a {exports['trial_rows']}-row trial, while they "
                     f"recorded: {times} s")  # fmt: skip
    lines += [f"FAIL {failure}" for failure in report["failures"]]
    lines.append("ok" if report["ok"] else "FAILED")
    return "\n".join(lines)


def _machine_idle() -> float:
    """Idle CPU time (s, idle + iowait, summed over the CPUs) of the whole machine so far.

    Busy time is what is left of wall time x CPUs: the kernel samples user and system time at
    its ticks, which undercounts the loops' short bursts between two ticks. Idle time is
    closer, not exact: it too can count a CPU idle through such bursts, so the machine's busy
    share can come out below the server's own CPU (docs/soak.md)."""
    values = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    return (int(values[3]) + int(values[4])) / os.sysconf("SC_CLK_TCK")


def soak(
    sessions: int,
    seconds: float,
    model: str,
    data: Path,
    viser_tabs: int = 0,
    sessions_per_loop: int | None = None,
    loop_cpus: str | None = None,
    unwatched: bool = False,
) -> dict[str, Any]:
    """Run the soak (server in a subprocess, database under `data`; its sessions per loop
    process and their CPUs `pbsc demo`'s default unless given; `unwatched`: the demo without
    Viser, no feedback stream read) and return the report."""
    from robot.kinematics import Kinematics
    from robot.model import resolve_model

    kinematics = Kinematics(resolve_model(model))
    step_before = loop_step_us(BENCH_STEPS)
    demo = _start_server(
        DemoOptions(
            data=data, model=model, max_sessions=sessions, sessions_per_loop=sessions_per_loop,
            loop_cpus=loop_cpus, no_viewer=unwatched,
        )
    )  # fmt: skip
    process, base, viser_url = demo.process, demo.base, demo.viser
    assert (viser_url is None) == unwatched  # Viser unless unwatched
    try:
        loops = sum(_is_loop_process(child) for child in _children(process.pid))
        load_start = os.getloadavg()
        idle_start, wall_start = _machine_idle(), time.time()
        runs, wall, exports, part_cpu = asyncio.run(
            _soak(
                Client(base), viser_url, sessions, seconds, viser_tabs, data,
                lambda: _cpu_parts(process.pid),
            )
        )  # fmt: skip
        server_cpu = sum(part_cpu.values())
    except SoakError as error:
        try:  # a killed server's sockets close a moment before it can be reaped
            process.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            raise error from None
        raise SoakError(
            f"{error}\nthe server had exited (status {process.returncode}); {_log_tail(data)}"
        ) from None
    finally:
        status = stop_demo(process, signal.SIGTERM, STOP_TIMEOUT)
    capacity = (time.time() - wall_start) * (os.cpu_count() or 1)
    busy = min(max(1.0 - (_machine_idle() - idle_start) / capacity, 0.0), 1.0)
    step_us = 0.5 * (step_before + loop_step_us(BENCH_STEPS))
    # CPU s per wall s over sessions: the tree's CPU per session and 1 ms period, in periods.
    period_cpu_us = 1e6 * server_cpu * DT / sessions
    parts_us = {part: 1e6 * cpu * DT / sessions for part, cpu in part_cpu.items()}
    checks = check_samples(data / DB_NAME, kinematics.lower, kinematics.upper)
    rows = [
        session_report(run, checks.get(run.id, SampleCheck()), wall, not unwatched) for run in runs
    ]
    failures = [f"session {s['id']}: {failure}" for s in rows for failure in s["failures"]]
    if status != 0:
        failures.append(f"the server exited with status {status}; {_log_tail(data)}")
    return {
        "sessions": rows,
        "seconds": wall,
        "loop_processes": loops,
        "viser_tabs": viser_tabs,
        "unwatched": unwatched,
        "loop_cpus": loop_cpus,
        "load_start": list(load_start),
        "load_end": list(os.getloadavg()),
        "server_cpu": server_cpu,
        "machine_busy": busy,
        "loop_step_us": step_us,
        "session_period_cpu_us": period_cpu_us,
        "session_period_cpu_steps": period_cpu_us / step_us,
        "session_period_cpu_parts_us": parts_us,
        "exports": exports,
        "targets": {"rtf": RTF_TARGET, "late_p99_ms": LATE_P99_TARGET_MS},
        "ok": not failures,
        "failures": failures,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sessions", type=int, default=4, metavar="N", help="concurrent sessions, 1-16"
    )
    parser.add_argument(
        "--minutes", type=float, default=10.0, metavar="M",
        help="length of the run in minutes, over 0 and up to 1440",
    )  # fmt: skip
    parser.add_argument(
        "--json", action="store_true", help="print the report as JSON, not as a table"
    )
    parser.add_argument(
        "--viser-tabs", type=int, default=0, metavar="N",
        help="make N of the sessions real Viser tabs in Chromium (software WebGL: each costs "
        "most of a core)",
    )  # fmt: skip
    add_shared_option(
        parser, "--sessions-per-loop",
        help="pbsc demo --sessions-per-loop: sessions per loop process, 1 to --sessions "
        f"(default: pbsc demo's, {SESSIONS_PER_LOOP})",
    )  # fmt: skip
    add_shared_option(
        parser, "--loop-cpus",
        help="pbsc demo --loop-cpus: the loops' CPUs (e.g. 1), the servers on the others "
        "(default: any CPU)",
    )  # fmt: skip
    add_shared_option(parser, "--model")
    parser.add_argument(
        "--unwatched", action="store_true",
        help="run the demo without Viser (--no-viewer) and read no feedback stream: the CPU "
        "the sessions cost with nobody watching them",
    )  # fmt: skip
    parser.add_argument(
        "--data", type=Path, default=None,
        help=f"keep the database ({DB_NAME}) and server.log in this folder (default: a "
        "temporary folder, removed afterwards)",
    )  # fmt: skip


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM as SIGINT: asyncio's handler of it, while the run's event loop runs, cancels the
    run's tasks and then raises KeyboardInterrupt (raised here, mid-loop, it left tasks and
    their futures unfinished, and tracebacks of them on stderr)."""
    signal.raise_signal(signal.SIGINT)


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.sessions <= 16:
        print(f"pbsc soak: --sessions = {args.sessions} is out of range [1, 16]", file=sys.stderr)
        return 2
    if not 0 <= args.viser_tabs <= args.sessions:
        print(
            f"pbsc soak: --viser-tabs = {args.viser_tabs} is out of range [0, {args.sessions}] "
            "(the sessions)", file=sys.stderr,
        )  # fmt: skip
        return 2
    if args.unwatched and args.viser_tabs:
        print("pbsc soak: --viser-tabs needs Viser, which --unwatched leaves out", file=sys.stderr)
        return 2
    if not (math.isfinite(args.minutes) and 0.0 < args.minutes <= 24 * 60):
        print(f"pbsc soak: --minutes = {args.minutes} is out of range (0, 1440]", file=sys.stderr)
        return 2
    if args.sessions_per_loop is not None and not 1 <= args.sessions_per_loop <= args.sessions:
        print(
            f"pbsc soak: --sessions-per-loop = {args.sessions_per_loop} is out of range "
            f"[1, {args.sessions}] (the sessions)", file=sys.stderr,
        )  # fmt: skip
        return 2
    if args.loop_cpus is not None:
        try:
            split_cpus(args.loop_cpus)
        except ValueError as error:
            print(f"pbsc soak: --loop-cpus {error}", file=sys.stderr)
            return 2
    try:
        resolve_model(args.model)  # here, not as the server's exit status after it started
    except ModelError as error:
        print(f"pbsc soak: --model {args.model}: {error}", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        if args.data is None:
            data = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="pbsc-soak-")))
        else:
            data = args.data
            data.mkdir(parents=True, exist_ok=True)
            if (data / DB_NAME).exists():
                print(
                    f"pbsc soak: {data / DB_NAME} exists; give a new --data folder", file=sys.stderr
                )
                return 2
        # SIGTERM stops the soak as Ctrl-C does, so that its server is stopped too (the default
        # action would end this process alone, the server and its sessions running on); Ctrl-C
        # too where the shell started it ignoring SIGINT (a background job).
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _interrupt)
        try:
            report = soak(
                args.sessions, 60.0 * args.minutes, args.model, data, args.viser_tabs,
                args.sessions_per_loop, args.loop_cpus, args.unwatched,
            )  # fmt: skip
        except SoakError as error:
            print(f"soak failed: {error}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("pbsc soak: stopped before the end; its server was stopped", file=sys.stderr)
            return 130
    print(json.dumps(report, indent=2) if args.json else format_table(report), flush=True)
    return 0 if report["ok"] else 1
