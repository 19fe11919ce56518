"""Where trials run: serially, on joblib processes, or on a Dask cluster; the one engine of
`pbsc study` and `pbsc sweep`.

Every trial is fully described by its `TrialSpec` (seeded, its law's parameters with it) and
each thread runs it on its own robot (`app.study.trials.thread_robot`), so a trial's record is
the same whichever way, in whichever order and on whichever thread it runs. `Engine.stream`
yields records as they finish, so a caller can write each to disk and let it go.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from app.study.trials import TrialRecord, TrialSpec, run_trial
from controller.errors import PbscError

CONNECT_TIMEOUT = 10.0
"""Seconds a Dask scheduler has to answer before the engine gives up on it."""
MAX_JOBS = 256
DASK_INSTALL = 'pip install "pbsc[dask]"'
"""What installs the Dask client --dask needs (pyproject.toml's `dask` extra)."""
DASK_SCHEMES = ("tcp", "tls", "ws", "wss")
"""Address schemes of distributed's comm backends (`distributed.comm.registry`) that a client
reaches over TCP, which the engine probes first: not inproc (within one process), nor ucx
(which needs UCX-Py, no dependency of pbsc)."""


class EngineError(PbscError, RuntimeError):
    """The engine cannot run: bad --jobs, a malformed --dask address, no Dask installed, or a
    Dask scheduler that does not answer; the message names the option."""


@dataclass(frozen=True, slots=True)
class Finished:
    """One finished trial, with the index of its spec in the sequence given to `stream`."""

    index: int
    record: TrialRecord


def _indexed(index: int, spec: TrialSpec) -> Finished:
    return Finished(index, run_trial(spec))


class Engine:
    """Runs trials serially (`jobs` 1), on `jobs` joblib processes, or on the Dask scheduler at
    `dask_address` (connected on construction: a scheduler that does not answer within
    CONNECT_TIMEOUT raises `EngineError` before any trial runs). Use it as a context manager."""

    def __init__(self, jobs: int = 1, dask_address: str | None = None) -> None:
        if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= MAX_JOBS:
            raise EngineError(f"--jobs = {jobs!r} is out of range [1, {MAX_JOBS}]")
        if dask_address is not None and jobs != 1:
            raise EngineError(f"--jobs {jobs} and --dask: give one (Dask's workers run trials)")
        self.jobs = jobs
        self.dask_address = dask_address
        self._client: Any = None if dask_address is None else _connect(dask_address)

    @property
    def where(self) -> str:
        """Where the trials run, in words."""
        return f"Dask at {self.dask_address}" if self.dask_address else f"{self.jobs} process(es)"

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def stream(self, specs: Sequence[TrialSpec]) -> Iterator[Finished]:
        """Run `specs`, yielding each trial as it finishes (in no particular order)."""
        if self._client is not None:
            from dask.distributed import as_completed

            futures = self._client.map(_indexed, range(len(specs)), specs, pure=False)
            for future in as_completed(futures, loop=self._client.loop):
                yield future.result()
                future.release()
        elif self.jobs == 1:
            for i, spec in enumerate(specs):
                yield Finished(i, run_trial(spec))
        else:
            from joblib import Parallel, delayed

            parallel = Parallel(n_jobs=self.jobs, return_as="generator_unordered")
            yield from parallel(delayed(_indexed)(i, spec) for i, spec in enumerate(specs))


def add_engine_options(parser: argparse.ArgumentParser, jobs: int | None) -> None:
    """--jobs N or --dask ADDRESS, one of them: where trials run (`Engine`'s arguments);
    `jobs`: --jobs's default (None: to tell a --jobs given from none)."""
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--jobs", type=int, default=jobs, metavar="N",
        help=f"parallel processes, 1-{MAX_JOBS} (default 1: serially)",
    )  # fmt: skip
    where.add_argument(
        "--dask", metavar="ADDRESS",
        help='Dask scheduler to send trials to, tcp://HOST:PORT (needs pip install "pbsc[dask]"; '
        "default: none, trials run here)",
    )  # fmt: skip


def scheduler_address(address: str) -> tuple[str, str, int]:
    """(scheme, host, port) of a Dask scheduler's `address`, `SCHEME://HOST:PORT` or
    `HOST:PORT` (tcp), as distributed parses it (`distributed.comm.addressing`); `EngineError`
    naming --dask for an empty or malformed one, or when distributed is not installed."""
    if not address.strip():
        raise EngineError("--dask is empty: give the scheduler's address, tcp://HOST:PORT")
    try:
        from distributed.comm.addressing import parse_address, parse_host_port
    except ImportError as e:  # dask itself is no dependency of pbsc: the extra brings it
        raise EngineError(
            f"--dask needs Dask's distributed client, which is not installed ({e}): {DASK_INSTALL}"
        ) from None
    form = "give SCHEME://HOST:PORT, e.g. tcp://127.0.0.1:8786, or HOST:PORT"
    if address != address.strip() or any(c.isspace() for c in address):
        raise EngineError(f"--dask {address!r} is not a scheduler address (a space in it); {form}")
    try:
        scheme, location = parse_address(address)
        host, port = parse_host_port(location)
    except (TypeError, ValueError) as e:
        raise EngineError(f"--dask {address!r} is not a scheduler address ({e}); {form}") from None
    if scheme not in DASK_SCHEMES:
        raise EngineError(
            f"--dask {address!r}: unknown scheme {scheme!r} (known: {', '.join(DASK_SCHEMES)})"
        )
    if not host:
        raise EngineError(f"--dask {address!r} names no host; {form}")
    if not 1 <= port <= 65535:
        raise EngineError(f"--dask {address!r}: port {port} is out of range [1, 65535]")
    return scheme, host, port


def _connect(address: str) -> Any:
    """A Dask client of the scheduler at `address` (checked by `scheduler_address`). The port is
    probed first with a plain TCP connect, so a closed port fails at once and a silent host
    within CONNECT_TIMEOUT, without a half-made client left to complain at exit."""
    import socket

    scheme, host, port = scheduler_address(address)
    try:
        from dask.distributed import Client
    except ImportError as e:
        message = f"--dask needs Dask, which is not installed ({e}): {DASK_INSTALL}"
        raise EngineError(message) from None
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT).close()
        return Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError) as e:
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise EngineError(
            f"--dask {address!r}: no scheduler answered within {CONNECT_TIMEOUT:g} s ({reason})"
        ) from None


def run_trials(
    specs: Sequence[TrialSpec],
    jobs: int = 1,
    dask_address: str | None = None,
    progress: bool = True,
) -> list[TrialRecord]:
    """Run `specs` on a new `Engine`; records come back in the order of `specs` whichever way
    they ran."""
    with Engine(jobs, dask_address) as engine:
        return collect(engine, specs, progress)


def collect(engine: Engine, specs: Sequence[TrialSpec], progress: bool = True) -> list[TrialRecord]:
    """Every record of `specs` run on `engine`, in the order of `specs`, with a progress bar."""
    from tqdm import tqdm

    records: list[TrialRecord | None] = [None] * len(specs)
    with tqdm(total=len(specs), unit="trial", disable=not progress, desc="trials") as bar:
        for done in engine.stream(specs):
            records[done.index] = done.record
            bar.update()
    return [r for r in records if r is not None]
