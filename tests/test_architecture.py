"""The tree reads as docs/architecture.md says: every module named there, one root exception, no
two classes or module-level constants with one name, and the one session API (app.live.session_api)
implemented in full by the in-process session and the loop-process proxy. The import layers and
the absence of cycles are import-linter's contracts (pyproject.toml, run by `.ci/run`)."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import re
from collections import defaultdict
from pathlib import Path

import pytest

from app.live.manager import SessionManager
from app.live.session import Session
from app.live.session_api import SessionHandle, Sessions
from app.live.transport.proxies import RemoteManager, RemoteSession
from controller.errors import PbscError

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("controller", "robot", "app")


def modules() -> list[str]:
    names = []
    for package in PACKAGES:
        names.append(package)
        names += [m.name for m in pkgutil.walk_packages([str(ROOT / package)], f"{package}.")]
    return names


def sources() -> list[Path]:
    return sorted(f for package in PACKAGES for f in (ROOT / package).rglob("*.py"))


def test_every_module_of_app_is_named_in_docs_architecture():
    text = (ROOT / "docs" / "architecture.md").read_text()
    missing = []
    for name in modules():
        if not name.startswith("app."):
            continue
        module = importlib.import_module(name)
        path = Path(module.__file__).relative_to(ROOT / "app")
        # named by its path within its folder's block, or as a package by its folder
        shown = path.parent.name + "/" if path.name == "__init__.py" else path.name
        if not re.search(rf"(?<!\w){re.escape(shown)}", text):
            missing.append(name)
    assert not missing, f"modules not named in docs/architecture.md: {missing}"


def test_every_package_says_what_it_holds_and_may_import():
    silent = [
        name
        for name in modules()
        if hasattr(importlib.import_module(name), "__path__")
        and "import" not in (importlib.import_module(name).__doc__ or "")
    ]
    assert not silent, f"packages whose __init__ docstring does not say what they import: {silent}"


def test_every_error_of_the_project_derives_from_the_one_root():
    strays = []
    for name in modules():
        for value in vars(importlib.import_module(name)).values():
            if (
                isinstance(value, type)
                and issubclass(value, Exception)
                and value.__module__ == name
                and not issubclass(value, PbscError)
                and not value.__name__.startswith("_")
            ):
                strays.append(f"{name}.{value.__name__}")
    assert not strays, f"errors not under controller.errors.PbscError: {strays}"


def test_no_two_classes_or_constants_share_a_name():
    places: dict[str, list[str]] = defaultdict(list)
    for file in sources():
        for node in ast.parse(file.read_text()).body:
            names = []
            if isinstance(node, ast.ClassDef):
                names = [node.name]
            elif isinstance(node, ast.Assign | ast.AnnAssign):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                names = [t.id for t in targets if isinstance(t, ast.Name)]
            for name in names:
                if name.lstrip("_")[:1].isupper():  # a class, a type alias or a CONSTANT
                    places[name].append(str(file.relative_to(ROOT)))
    shared = {name: files for name, files in places.items() if len(files) > 1}
    assert not shared, f"one name, several things: {shared}"


def _methods(protocol: type) -> dict[str, inspect.Signature]:
    return {
        name: inspect.signature(member)
        for name, member in vars(protocol).items()
        if callable(member) and not name.startswith("_")
    }


def _properties(protocol: type) -> list[str]:
    return [name for name, member in vars(protocol).items() if isinstance(member, property)]


@pytest.mark.parametrize(
    "protocol, implementations",
    [(SessionHandle, (Session, RemoteSession)), (Sessions, (SessionManager, RemoteManager))],
)
def test_the_session_api_is_implemented_in_full_where_sessions_run(protocol, implementations):
    """The same methods with the same parameters, and every property, on both sides."""
    for cls in implementations:
        init = inspect.getsource(cls.__init__)
        for name in _properties(protocol):
            assert hasattr(cls, name) or f"self.{name} " in init or f"self.{name}:" in init, (
                f"{cls.__name__} has no {name}"
            )
        for name, wanted in _methods(protocol).items():
            method = getattr(cls, name, None)
            assert method is not None, f"{cls.__name__} has no {name}"
            got = inspect.signature(method)
            assert list(got.parameters) == list(wanted.parameters), (
                f"{cls.__name__}.{name}{got} is not {protocol.__name__}.{name}{wanted}"
            )
