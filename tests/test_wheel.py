"""A built wheel, installed (not editable) in a fresh virtual environment, serves the feedback
page and the Viser page: web_assets and the bundled model ship as package data.

The venv sees the packages of the interpreter running the tests, wherever they are installed
(the system's, or a user's virtual environment: `parent_site_packages`), so nothing is
downloaded; they include pbsc installed editable, and the test proves that the venv imports its
own copy.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import venv
from pathlib import Path

import httpx
import pytest

from app.tools.harness import free_port, printed_demo

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("controller", "robot", "app", "pyproject.toml", "README.md")
FIRST_START = 600.0
"""Liveness bound (s) of the installed demo's first start: with no numba cache beside the
installed sources yet, it compiles the 1 kHz period's kernels first (about 30 s of CPU on the
2-core machine, over 60 s of wall time beside a `pbsc soak`, docs/live.md)."""


def parent_site_packages() -> list[str]:
    """The site-packages folders of the interpreter running the tests (a venv's and, if it sees
    them, its base's), in its own order."""
    return [entry for entry in sys.path if Path(entry).name in ("site-packages", "dist-packages")]


def run(*command: str | Path, cwd: Path) -> str:
    done = subprocess.run(
        [str(c) for c in command], cwd=cwd, capture_output=True, text=True, timeout=240
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def test_a_wheel_installed_in_a_fresh_venv_serves_the_feedback_and_viser_pages(tmp_path):
    # Built from a copy of the sources, so that setuptools' build/ never lands in the checkout.
    source = tmp_path / "source"
    source.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(
                ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__")
            )
        else:
            shutil.copy(ROOT / name, source / name)
    wheels = tmp_path / "wheels"
    run(sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", wheels, source, cwd=tmp_path)
    (wheel,) = wheels.glob("pbsc-*.whl")
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = env_dir / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    # The venv's own site-packages first, then the test interpreter's (a .pth adds each folder
    # to sys.path, but does not run the .pth files in it, such as the editable pbsc's finder).
    (site / "site-packages" / "parent.pth").write_text("\n".join(parent_site_packages()) + "\n")
    # pip of the test interpreter, told to install into the venv; the dependencies are found
    # in the folders of parent.pth, so nothing is downloaded.
    run(sys.executable, "-m", "pip", "--python", python, "install", "--no-index", "-q", wheel,
        cwd=tmp_path)  # fmt: skip
    where = run(python, "-c", "import app, robot.model as m; print(app.__file__); "
                "print(m.BUNDLED_PATH)", cwd=tmp_path).split()  # fmt: skip
    for found in where:
        assert Path(found).is_relative_to(site / "site-packages"), where
    assert Path(where[1]).is_file()
    command = [env_dir / "bin" / "pbsc", "demo", "--viser-port", str(free_port()),
               "--api-port", str(free_port()), "--data", tmp_path / "data"]  # fmt: skip
    with printed_demo(command, cwd=tmp_path, timeout=FIRST_START) as (_, printed):
        page = httpx.get(f"{printed.api}/feedback", timeout=10)
        assert page.status_code == 200 and "feedback.js" in page.text
        script = httpx.get(f"{printed.api}/assets/feedback.js", timeout=10)
        assert script.status_code == 200
        viser_page = httpx.get(printed.viser, timeout=10)
        assert viser_page.status_code == 200 and "<html" in viser_page.text.lower()
