"""Every parameter of the law in one typed, validated object, on the project's one idiom for
parameters (`ranged` fields of a `RangedParams` dataclass), and the control period `DT`.

Each field carries its range, unit and meaning in its metadata, so the GUI, the REST API, the
replay `--params` file and the docs all read the same table. Nothing is silently clamped: a value
out of range raises `ParameterError` naming the parameter, the value and the range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, Self, get_args, get_origin, get_type_hints

from controller.errors import PbscError

Mode = Literal["standalone", "shared", "impedance"]
"""The law's three modes (the paper's standalone, SC and IC)."""
MODES: tuple[Mode, ...] = get_args(Mode)

IC = Literal["force_field", "reference_point"]
"""The impedance mode's fields, by name (docs/controller.md): the default first."""
ICS: tuple[IC, ...] = get_args(IC)


DT = 0.001
"""The control period (s): libfranka's interfaces run at 1 kHz. The default of `LawParams.dt`
and the period robot/ runs at; defined here because controller/ imports nothing of robot/."""


class ParameterError(PbscError, ValueError):
    """A parameter is unknown, of the wrong type, or out of its range."""


def ranged(
    default: float | bool | tuple[float, ...] | None,
    low: float,
    high: float,
    unit: str,
    doc: str,
    *,
    low_open: bool = False,
) -> Any:
    """A dataclass field with its range [low, high] ((low, high] if `low_open`), unit and
    meaning, for `RangedParams`. The field's annotation gives its kind: `bool`, `int`, `float`,
    a tuple of floats (each component in the range), any of them `| None`."""
    return field(
        default=default,
        metadata={"range": (low, high), "low_open": low_open, "unit": unit, "doc": doc},
    )


def named(default: str, names: tuple[str, ...], doc: str) -> Any:
    """A dataclass field that holds one of `names`, for `RangedParams` (checked on
    construction like a `ranged` one; not a row of `table`, which lists numbers)."""
    return field(default=default, metadata={"choices": names, "doc": doc})


@dataclass(frozen=True, slots=True)
class _Spec:
    """What `RangedParams` checks of one `ranged` field."""

    name: str
    kind: type
    """bool, int or float (of each component, for a tuple)."""
    length: int | None
    """Components of a tuple field; None for a scalar."""
    optional: bool
    """None is a value (it means "off")."""
    low: float
    high: float
    low_open: bool


def _number(x: float) -> str:
    """A range bound as typed (`:g` would print 4499.999 as 4500)."""
    return f"{x:.15g}"


_SPECS: dict[type, tuple[_Spec, ...]] = {}
"""`_specs` of each class seen."""


def _specs(cls: type) -> tuple[_Spec, ...]:
    """The `ranged` fields of the dataclass `cls`, their kinds read from its annotations once."""
    if cls in _SPECS:
        return _SPECS[cls]
    hints = get_type_hints(cls)
    specs = []
    for f in dataclasses.fields(cls):
        if "range" not in f.metadata:
            continue
        hint, optional = hints[f.name], False
        if type(None) in get_args(hint):
            (hint,) = (a for a in get_args(hint) if a is not type(None))
            optional = True
        length = None
        if get_origin(hint) is tuple:
            components = get_args(hint)
            length, hint = len(components), components[0]
        low, high = f.metadata["range"]
        specs.append(_Spec(f.name, hint, length, optional, low, high, f.metadata["low_open"]))
    _SPECS[cls] = tuple(specs)
    return _SPECS[cls]


def _checked(spec: _Spec, name: str, value: Any) -> Any:
    """`value` of one scalar, checked against `spec`; numbers of a float field as floats."""
    if spec.kind is bool:
        if not isinstance(value, bool):
            raise ParameterError(f"{name} must be true or false, got {value!r}")
        return value
    integer = spec.kind is int
    if isinstance(value, bool) or not isinstance(value, int if integer else int | float):
        what = "an integer" if integer else "a number"
        raise ParameterError(f"{name} must be {what}{' or None' * spec.optional}, got {value!r}")
    above = value > spec.low if spec.low_open else value >= spec.low
    if not (math.isfinite(value) and above and value <= spec.high):
        bracket = "(" if spec.low_open else "["
        raise ParameterError(
            f"{name} = {value!r} is out of range "
            f"{bracket}{_number(spec.low)}, {_number(spec.high)}]"
        )
    return value if integer else float(value)


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _field_names(cls: type) -> tuple[str, ...]:
    """The names of the dataclass `cls`'s fields, in order, found once (`dataclasses.fields`
    walks them again at each call, and a live session's snapshot asks for its parameters 66
    times a second)."""
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(f.name for f in dataclasses.fields(cls))
    return names


class RangedParams:
    """What a frozen dataclass of `ranged` fields shares: range checks on construction, a
    mapping form and a table of the fields. A subclass with checks across fields overrides
    `__post_init__` and calls `_check_ranges` first. A field made without `ranged` (a seed) is
    not checked. Used by `LawParams`, `MetricParams`, robot/'s parameters and the volunteers'
    hands."""

    __slots__ = ()
    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]
    """Declared for the type checker: every subclass is a dataclass."""
    kind: ClassVar[str] = "parameter"
    """How the refusal of an unknown name calls a field ("unknown <kind> 'x'")."""

    def __post_init__(self) -> None:
        self._check_ranges()

    def _check_ranges(self) -> None:
        """Refuse a value of the wrong kind or out of its range, or a name not among a `named`
        field's; store numbers of float fields as floats and tuple fields as tuples."""
        for spec in _specs(type(self)):
            value = getattr(self, spec.name)
            if value is None and spec.optional:
                continue
            if spec.length is None:
                checked = _checked(spec, spec.name, value)
            else:
                if not isinstance(value, tuple | list) or len(value) != spec.length:
                    raise ParameterError(
                        f"{spec.name} = {value!r} must have {spec.length} components"
                    )
                checked = tuple(_checked(spec, f"{spec.name}[{i}]", v) for i, v in enumerate(value))
            object.__setattr__(self, spec.name, checked)
        for name, names in self.choices().items():
            value = getattr(self, name)
            if value not in names:
                raise ParameterError(f"{name} must be one of {', '.join(names)}, got {value!r}")

    @classmethod
    def choices(cls) -> dict[str, tuple[str, ...]]:
        """The names each `named` field may hold."""
        return {
            f.name: f.metadata["choices"]
            for f in dataclasses.fields(cls)
            if "choices" in f.metadata
        }

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Self:
        """Build from a mapping of field names (missing ones take their default); an unknown
        name is refused, naming it."""
        known = _field_names(cls)
        for key in values:
            if key not in known:
                names = ", ".join(sorted(known))
                raise ParameterError(f"unknown {cls.kind} {key!r}; known: {names}")
        return cls(**values)

    def replace(self, **changes: Any) -> Self:
        """A copy with some fields changed (validated like the constructor)."""
        return self.from_dict({**self.as_dict(), **changes})

    def as_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in _field_names(type(self))}

    @classmethod
    def table(cls) -> list[dict[str, Any]]:
        """One row per `ranged` field: name, default, range, unit, doc (for GUIs and docs)."""
        return [
            {
                "name": f.name,
                "default": f.default,
                "range": f.metadata["range"],
                "unit": f.metadata["unit"],
                "doc": f.metadata["doc"],
            }
            for f in dataclasses.fields(cls)
            if "range" in f.metadata
        ]


@dataclass(frozen=True, slots=True)
class LawParams(RangedParams):
    """Parameters of the law; defaults are the paper's (Sec. 3.1) and DESIGN.md's."""

    mass: float = ranged(1.0, 1e-3, 100.0, "kg", "virtual mass M of the admittance, eq. (2)")
    damping: float = ranged(
        83.3, 1e-3, 1e4, "N s/m", "virtual damping B of the admittance, eq. (2)"
    )
    force_deadband: float = ranged(
        0.0, 0.0, 50.0, "N", "force norm below which the admittance sees zero force"
    )
    attraction: float = ranged(1.0, 0.0, 100.0, "1/s", "attraction gain K_a of eq. (3)")
    dilation: float = ranged(1.02, 1.0001, 10.0, "", "sphere dilation index lambda, Sec. 2.4")
    rho_min: float = ranged(0.015, 1e-4, 1.0, "m", "minimum radius rho_min of the sphere S")
    smoothness_weight: float = ranged(0.5, 0.0, 1.0, "", "weight w_1 of smoothness, eq. (6)")
    directness_weight: float = ranged(0.5, 0.0, 1.0, "", "weight w_2 of directness, eq. (6)")
    smoothness_slope: float = ranged(1.0, 0.0, 100.0, "1/rad", "slope C_1 of smoothness, eq. (7)")
    smoothness_lag: int = ranged(
        1, 1, 1000, "periods", "smoothness compares a command with the v_s executed this many "
        "periods before (the paper's 1 kHz loop: one), eq. (7)",
    )  # fmt: skip
    directness_slope: float = ranged(1.0, 0.0, 100.0, "1/rad", "slope C_2 of directness, eq. (8)")
    cutoff_hz: float = ranged(5.0, 0.01, 500.0, "Hz", "cut-off f_c of the low-pass on v_s")
    v_max: float = ranged(0.20, 1e-3, 2.0, "m/s", "saturation of the norm of v_s")
    input_gate: bool = ranged(True, 0, 1, "", "shared mode moves only while |f| > input_threshold")
    input_threshold: float = ranged(
        1.0, 0.0, 50.0, "N", "|f| above which the person contributes (gate, IC reference_point, IL)"
    )
    ic: IC = named(
        "force_field", ICS, "IC: the impedance mode's field (force_field, reference_point)"
    )
    band_radius: float = ranged(
        0.005, 0.0, 0.5, "m", "IC force_field: half-width r_h of the force-free band"
    )
    field_range: float = ranged(
        0.010, 0.0, 0.5, "m", "IC force_field: distance r_r where the forces reach full strength"
    )
    field_normal_force: float = ranged(
        0.833, 0.0, 50.0, "N", "IC force_field: full normal force F_n toward the path"
    )
    field_tangential_force: float = ranged(
        1.2495, 0.0, 50.0, "N", "IC force_field: full tangential force F_t along the path"
    )
    tunnel_radius: float = ranged(
        0.005, 0.0, 0.5, "m", "IC reference_point: radius r_t of the force-free tunnel"
    )
    normal_stiffness: float = ranged(
        300.0, 0.0, 1e4, "N/m", "IC reference_point: spring K_n toward the path"
    )
    normal_damping: float = ranged(
        10.0, 0.0, 1e3, "N s/m", "IC reference_point: damping on the normal velocity"
    )
    tangential_force: float = ranged(
        0.0, 0.0, 50.0, "N", "IC reference_point: constant push F_c along the direction of travel"
    )
    reference_speed: float = ranged(
        0.08, 0.0, 1.0, "m/s", "IC reference_point: pace of the reference point (0: no reference)"
    )
    reference_stiffness: float = ranged(
        300.0, 0.0, 1e4, "N/m", "IC reference_point: spring K_t along the path toward the reference"
    )
    reference_window: float = ranged(
        0.005, 0.0, 0.5, "m", "IC reference_point: force-free arc around the reference point"
    )
    reference_lead: float = ranged(
        0.02, 0.0, 0.5, "m", "IC reference_point: largest arc between the reference and the EE"
    )
    dt: float = ranged(DT, 1e-5, 0.1, "s", "control period")

    def __post_init__(self) -> None:
        self._check_ranges()
        if self.smoothness_weight + self.directness_weight <= 0.0:
            raise ParameterError("smoothness_weight + directness_weight must be > 0, got 0")
        if self.field_range <= self.band_radius:
            raise ParameterError(
                f"field_range = {self.field_range!r} must be > band_radius = {self.band_radius!r}"
            )

    def for_mode(self, mode: str) -> LawParams:
        """The parameters that decide a run of `mode`: outside impedance, the IC's fields (their
        docs start "IC") at their defaults, since they change nothing there; so two trials that
        differ only by them are one trial (a sweep runs it once)."""
        if mode == "impedance":
            return self
        return self.replace(**{name: _DEFAULT_LAW[name] for name in IMPEDANCE_FIELDS})


IMPEDANCE_FIELDS = tuple(
    f.name for f in dataclasses.fields(LawParams) if f.metadata.get("doc", "").startswith("IC")
)
"""The `LawParams` fields only the impedance mode reads."""
_DEFAULT_LAW = LawParams().as_dict()
