"""Populations of simulated volunteers: the JSON file, and seeded draws from named populations.

File (UTF-8 JSON), documented field by field in docs/study.md:

    {"volunteers": [
        {"id": "V01", "seed": 11, "skill": "average",
         "hands": {"dominant": {"delay": 0.12, ...}, "non-dominant": {...}}},
        ...]}

`id` (non-empty string, unique), `seed` (integer >= 0), `hands` with both "dominant" and
"non-dominant", each a mapping of `PersonParams` fields (missing fields take their default);
`skill` is an optional free label. Any other key is refused.
"""

from __future__ import annotations

import json
import math
import pathlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.loop.conditions import HANDS
from app.loop.person import PersonParams, non_dominant
from controller.errors import PbscError
from controller.params import ParameterError


@dataclass(frozen=True, slots=True)
class Level:
    """One kind of person in a population: its share, and a uniform (low, high) range per
    `PersonParams` field of the dominant hand (radius_bias: a Gaussian (mean, std) instead)."""

    name: str
    share: float
    ranges: dict[str, tuple[float, float]]


@dataclass(frozen=True, slots=True)
class Population:
    """A named population to draw volunteers from (docs/study.md gives the source of each
    range)."""

    levels: tuple[Level, ...]
    asymmetry: tuple[float, float]
    """Range of the dominant/non-dominant asymmetry (`app.loop.person.non_dominant`)."""


_HEALTHY = {
    "speed": (0.06, 0.12), "speed_noise": (0.05, 0.15), "radius_bias": (0.0, 0.04),
    "delay": (0.10, 0.15), "duration": (0.3, 0.5), "phase_correction": (0.3, 0.7),
    "correction": (0.1, 0.3), "aim_noise": (0.05, 0.15), "stiffness": (200.0, 400.0),
    "damping": (6.0, 14.0), "tremor": (0.2, 0.4),
}  # fmt: skip
_CEILING = {"force_ceiling": (1.0, 3.0)}
"""A timid person's first force ceiling, N: about the force the FR3 needs to move at all (the
real path's 2 N dead-band, the law's 1 N input gate), since "lack of human force often leads
to robot intermittent stops" (Sec. 4); the range is an assumption (docs/study.md)."""
POPULATIONS = {
    # The paper's volunteers (Sec. 3.1): healthy, right-handed, "people who performed well on
    # their own", some unfamiliar with robots and timid (Sec. 4: "did not affect all users"),
    # some "equally good with both hands" (asymmetry from 0).
    "paper": Population(
        levels=(
            Level("confident", 0.7, _HEALTHY),
            Level("timid", 0.3, {**_HEALTHY, "timidity": (0.5, 0.8), **_CEILING}),
        ),
        asymmetry=(0.0, 1.0),
    ),
    # The population of earlier releases: 30 % unsteady, every non-dominant hand worse.
    "mixed-skill": Population(
        levels=(
            Level("skilled", 0.3, {**_HEALTHY, "speed": (0.07, 0.12), "delay": (0.10, 0.13),
                                   "aim_noise": (0.03, 0.08), "correction": (0.2, 0.3)}),
            Level("average", 0.4, {**_HEALTHY, "speed": (0.06, 0.10), "delay": (0.12, 0.16),
                                   "aim_noise": (0.08, 0.15), "radius_bias": (0.01, 0.04)}),
            Level("unsteady", 0.3, {**_HEALTHY, "speed": (0.05, 0.08), "delay": (0.15, 0.20),
                                    "aim_noise": (0.15, 0.3), "correction": (0.05, 0.15),
                                    "tremor": (0.5, 0.9), "timidity": (0.4, 0.7), **_CEILING,
                                    "radius_bias": (0.015, 0.065)}),
        ),
        asymmetry=(0.2, 1.0),
    ),
}  # fmt: skip
"""The populations `draw_population` knows, by name."""


class PopulationError(PbscError, ValueError):
    """A population file is unreadable or malformed; the message names the file and the key."""


@dataclass(frozen=True, slots=True)
class VolunteerSpec:
    """One simulated volunteer: id, seed and the parameters of each hand."""

    id: str
    seed: int
    hands: dict[str, PersonParams]
    """Parameters by hand name ("dominant", "non-dominant")."""
    skill: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "seed": self.seed,
            "skill": self.skill,
            "hands": {hand: self.hands[hand].as_dict() for hand in HANDS},
        }


def draw_population(
    n: int, seed: int, population: str = "paper", pace: tuple[float, float] | None = None
) -> list[VolunteerSpec]:
    """`n` volunteers V01.. drawn from the named population (see POPULATIONS); `pace` (m/s)
    replaces every level's `speed` range (the draw is otherwise the same, value for value)."""
    if not (isinstance(n, int) and 1 <= n <= 1000):
        raise ParameterError(f"volunteers = {n!r} is out of range [1, 1000]")
    if population not in POPULATIONS:
        raise ParameterError(
            f"population must be one of {', '.join(POPULATIONS)}, got {population!r}"
        )
    kind = POPULATIONS[population]
    shares = [level.share for level in kind.levels]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x9E3779B9]))
    out = []
    for i in range(n):
        level = kind.levels[int(rng.choice(len(shares), p=shares))]
        values = {}
        for name, (low, high) in level.ranges.items():
            if name == "speed" and pace is not None:
                low, high = pace
            if name == "radius_bias":
                values[name] = float(np.clip(rng.normal(low, high), -0.3, 0.3))
            else:
                values[name] = float(rng.uniform(low, high))
        dominant = PersonParams(**values)
        asymmetry = float(rng.uniform(*kind.asymmetry))
        out.append(
            VolunteerSpec(
                id=f"V{i + 1:02d}",
                seed=int(rng.integers(0, 2**31)),
                hands={"dominant": dominant, "non-dominant": non_dominant(dominant, asymmetry)},
                skill=level.name,
            )
        )
    return out


def save_population(volunteers: list[VolunteerSpec], file: str | pathlib.Path) -> None:
    """Write `volunteers` as a population file."""
    data = {"volunteers": [v.as_dict() for v in volunteers]}
    pathlib.Path(file).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")


def read_json(file: str | pathlib.Path, error: type[ValueError]) -> Any:
    """The JSON value in a UTF-8 file; unreadable or invalid, `error` naming the file."""
    try:
        return json.loads(pathlib.Path(file).read_text(encoding="utf-8"))
    except OSError as e:
        raise error(f"{file}: cannot read: {e.strerror or e}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise error(f"{file}: not valid JSON: {e}") from None


def load_population(file: str | pathlib.Path) -> list[VolunteerSpec]:
    """Read a population file; any problem raises `PopulationError` naming the file and key."""
    data = read_json(file, PopulationError)
    try:
        return _parse(data)
    except _KeyProblem as e:
        raise PopulationError(f"{file}: key {e.key}: {e.problem}") from None


class _KeyProblem(Exception):
    def __init__(self, key: str, problem: str) -> None:
        super().__init__(key, problem)
        self.key, self.problem = key, problem


def _parse(data: Any) -> list[VolunteerSpec]:
    if not isinstance(data, dict):
        raise _KeyProblem("(top level)", "must be an object with key 'volunteers'")
    for key in data:
        if key != "volunteers":
            raise _KeyProblem(key, "unknown key (expected only 'volunteers')")
    if "volunteers" not in data:
        raise _KeyProblem("volunteers", "missing")
    entries = data["volunteers"]
    if not isinstance(entries, list) or not entries:
        raise _KeyProblem("volunteers", "must be a non-empty list")
    out: list[VolunteerSpec] = []
    seen: set[str] = set()
    for i, entry in enumerate(entries):
        where = f"volunteers[{i}]"
        if not isinstance(entry, dict):
            raise _KeyProblem(where, "must be an object")
        for key in entry:
            if key not in ("id", "seed", "skill", "hands"):
                raise _KeyProblem(f"{where}.{key}", "unknown key")
        for key in ("id", "seed", "hands"):
            if key not in entry:
                raise _KeyProblem(f"{where}.{key}", "missing")
        vid = entry["id"]
        if not isinstance(vid, str) or not vid.strip():
            raise _KeyProblem(f"{where}.id", f"must be a non-empty string, got {vid!r}")
        if vid in seen:
            raise _KeyProblem(f"{where}.id", f"duplicate id {vid!r}")
        seen.add(vid)
        seed = entry["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise _KeyProblem(f"{where}.seed", f"must be an integer >= 0, got {seed!r}")
        skill = entry.get("skill", "")
        if not isinstance(skill, str):
            raise _KeyProblem(f"{where}.skill", f"must be a string, got {skill!r}")
        out.append(VolunteerSpec(vid, seed, _parse_hands(entry["hands"], f"{where}.hands"), skill))
    return out


def _parse_hands(hands: Any, where: str) -> dict[str, PersonParams]:
    if not isinstance(hands, dict):
        raise _KeyProblem(where, "must be an object with 'dominant' and 'non-dominant'")
    for key in hands:
        if key not in HANDS:
            raise _KeyProblem(f"{where}.{key}", "unknown hand (expected dominant, non-dominant)")
    parsed: dict[str, PersonParams] = {}
    for hand in HANDS:
        if hand not in hands:
            raise _KeyProblem(f"{where}.{hand}", "missing")
        values = hands[hand]
        if not isinstance(values, dict):
            raise _KeyProblem(f"{where}.{hand}", "must be an object of person parameters")
        known = PersonParams.__dataclass_fields__
        for name, value in values.items():
            if name not in known:
                raise _KeyProblem(f"{where}.{hand}.{name}", "unknown person parameter")
            if value is None:
                continue  # "off" for an optional parameter (force_ceiling); checked below
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise _KeyProblem(f"{where}.{hand}.{name}", f"must be a number, got {value!r}")
            if not math.isfinite(value):
                raise _KeyProblem(f"{where}.{hand}.{name}", f"must be finite, got {value!r}")
        try:
            parsed[hand] = PersonParams.from_dict(values)
        except ParameterError as e:
            name = str(e).split(" ", 1)[0]
            key = f"{where}.{hand}.{name}" if name in known else f"{where}.{hand}"
            raise _KeyProblem(key, str(e)) from None
    return parsed
