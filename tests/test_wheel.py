"""A built wheel, installed (not editable) in a fresh virtual environment, serves the feedback
page and the Viser page: web_assets and the bundled model ship as package data.

The venv sees the system's packages (so nothing is downloaded), which on a development machine
include pbsc installed editable: the test proves that the venv imports its own copy.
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
    venv.EnvBuilder(system_site_packages=True, with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    # pip of the system, told to install into the venv; the dependencies are the system's.
    run(sys.executable, "-m", "pip", "--python", python, "install", "--no-index", "-q", wheel,
        cwd=tmp_path)  # fmt: skip
    where = run(python, "-c", "import app, robot.model as m; print(app.__file__); "
                "print(m.BUNDLED_PATH)", cwd=tmp_path).split()  # fmt: skip
    site = env_dir / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    for found in where:
        assert Path(found).is_relative_to(site / "site-packages"), where
    assert Path(where[1]).is_file()
    command = [env_dir / "bin" / "pbsc", "demo", "--viser-port", str(free_port()),
               "--api-port", str(free_port()), "--data", tmp_path / "data"]  # fmt: skip
    with printed_demo(command, cwd=tmp_path) as (_, printed):
        page = httpx.get(f"{printed.api}/feedback", timeout=10)
        assert page.status_code == 200 and "feedback.js" in page.text
        script = httpx.get(f"{printed.api}/assets/feedback.js", timeout=10)
        assert script.status_code == 200
        viser_page = httpx.get(printed.viser, timeout=10)
        assert viser_page.status_code == 200 and "<html" in viser_page.text.lower()
