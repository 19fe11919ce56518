"""examples/analyse_trials.ipynb runs on a fresh `pbsc export` and draws its figure, so the
example cannot rot; what it says to install (pyproject.toml's `notebook` extra) brings what it
imports and what runs it.

The database is recorded through the Recorder (its writer computes each trial's metrics, as for a
trial in the browser): two volunteers trace the study's circle for its 4 loops in each hand and
mode, each trial with its own radial wobble, plus one trial stopped after a loop, which the
notebook must leave out. `pbsc export` turns it into Parquet; nbclient executes the notebook on
that folder with the python3 kernel.
"""

from __future__ import annotations

import ast
import importlib.metadata
import os
import re
import sys
import tomllib
from pathlib import Path

import nbformat
import numpy as np
import pytest

from app.cli import main
from app.loop.conditions import HANDS
from app.loop.samples import COLUMN, SAMPLE_COLUMNS, vector_columns
from app.recording.recorder import Recorder
from controller import Circle
from controller.params import MODES

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "examples" / "analyse_trials.ipynb"
CIRCLE = Circle((0.5, 0.0, 0.5), 0.05)
RATE_HZ = 100.0
"""Sample rate of the made-up trials (the metrics need no 1 kHz)."""
LOOP_SECONDS = 5.0


def traced_rows(loops: float, wobble: float, seed: int) -> np.ndarray:
    """Rows of a hand tracing CIRCLE `loops` times (clockwise, as the study), its radius off by
    up to `wobble` (m)."""
    rng = np.random.default_rng(seed)
    t = np.arange(1, int(loops * LOOP_SECONDS * RATE_HZ) + 1) / RATE_HZ
    angle = -2.0 * np.pi * t / LOOP_SECONDS
    radius = CIRCLE.radius + wobble * np.sin(3.0 * angle + rng.uniform(0.0, 2.0 * np.pi))
    rows = np.zeros((len(t), len(SAMPLE_COLUMNS)))
    rows[:, COLUMN["t"]] = t
    rows[:, vector_columns("x")] = np.column_stack(
        [0.5 + radius * np.cos(angle), radius * np.sin(angle), np.full_like(t, 0.5)]
    )
    tangent = np.column_stack([np.sin(angle), -np.cos(angle), np.zeros_like(t)])
    speed = 2.0 * np.pi * CIRCLE.radius / LOOP_SECONDS
    rows[:, vector_columns("v_h")] = rows[:, vector_columns("v_s")] = speed * tangent
    rows[:, vector_columns("f")] = (2.0 + 100.0 * wobble) * tangent
    for name in ("eta_h", "eta_r", "eta_s", "eta_exec"):
        rows[:, COLUMN[name]] = 0.9 - 5.0 * wobble
    return rows


def _names(requirements: list[str]) -> set[str]:
    """The distributions `requirements` (PEP 508 strings) name, normalised (PEP 503)."""
    names = (re.match(r"[A-Za-z0-9._-]+", r)[0] for r in requirements)
    return {re.sub(r"[-_.]+", "-", name).lower() for name in names}


def test_the_notebook_extra_brings_what_the_notebook_imports_and_what_runs_it():
    """`pip install -e ".[notebook]"`, as its first cell says: every package its cells import
    (and pyarrow, which pandas' read_parquet needs) is a dependency of pbsc or of the extra, and
    the extra has `jupyter execute` (nbclient), its python3 kernel (ipykernel) and JupyterLab."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extra = _names(project["optional-dependencies"]["notebook"])
    available = _names(project["dependencies"]) | extra
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    assert 'pip install -e ".[notebook]"' in notebook.cells[0].source
    imported = {"pyarrow"}
    for cell in notebook.cells:
        if cell.cell_type == "code":
            for node in ast.walk(ast.parse(cell.source)):
                if isinstance(node, ast.Import):
                    imported |= {alias.name.partition(".")[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.module:
                    imported.add(node.module.partition(".")[0])
    third_party = imported - set(sys.stdlib_module_names) - {"app", "controller", "robot"}
    assert {"pandas", "matplotlib", "numpy"} <= third_party
    distributions = importlib.metadata.packages_distributions()
    for module in third_party:
        assert _names(distributions.get(module, [module])) & available, module
    assert {"nbclient", "ipykernel", "jupyterlab"} <= extra


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    """The folder `pbsc export` wrote from a database of 19 recorded trials: two volunteers'
    of 4 loops, a third's of 2 loops (a participant given 2 loops per trial), one stopped."""
    folder = tmp_path_factory.mktemp("study")
    recorder = Recorder(folder / "pbsc.sqlite3")
    trials = [(v, h, m, 4, 4.2) for v in (1, 2) for h in HANDS for m in MODES]
    trials += [(3, h, m, 2, 2.2) for h in HANDS for m in MODES]
    trials.append((1, "dominant", "shared", 4, 1.5))  # stopped, left out
    for seed, (volunteer, hand, mode, loops, traced) in enumerate(trials):
        trial_id = recorder.begin_trial(
            f"s{seed}", f"V0{volunteer}", hand, mode, {"v_max": 0.2}, CIRCLE.as_dict(), loops
        )
        wobble = 0.001 * volunteer * (1 + MODES.index(mode)) * (1 + HANDS.index(hand))
        recorder.append(trial_id, traced_rows(traced, wobble, seed))
        recorder.end_trial(trial_id, "completed" if traced > loops else "stopped", CIRCLE)
    assert recorder.flush()
    recorder.close()
    out = folder / "export"
    assert main(["export", "--db", str(folder / "pbsc.sqlite3"), "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_the_notebook_redraws_fig8_from_an_export(exported, monkeypatch) -> None:
    nbclient = pytest.importorskip("nbclient", reason="nbclient is not installed (the test extra)")
    monkeypatch.setenv("PBSC_EXPORT", str(exported))
    # The kernel imports this checkout's app and controller, not an installed copy.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    assert notebook.cells[0].cell_type == "markdown"
    client = nbclient.NotebookClient(
        notebook, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute()  # raises CellExecutionError, with the cell and its traceback, on an error
    figure = exported / "fig8_force_rmspe.png"
    assert figure.stat().st_size > 10_000
    text = "".join(out.get("text", "") for cell in notebook.cells if cell.cell_type == "code"
                   for out in cell.outputs)  # fmt: skip
    assert "18 completed trials of 19, 3 volunteer(s)" in text
