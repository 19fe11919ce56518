"""Local performance of a command, Sec. 2.3, eqs. (6)-(8).

Each factor is a small pure function `(v, context, slope) -> eta in [0, 1]`; the set is open
(the paper names safety as future work): register one in `FACTORS` and give it a weight and slope.
The total is the weighted mean of the factors, eq. (6). A command of norm < EPS has eta = 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from controller.vec import EPS, Vec, angle, norm


@dataclass(slots=True)
class Context:
    """What the factors may look at: the previously executed command and the path tangent."""

    v_prev: Vec
    """The v_s sent at the previous step (after filter and saturation), m/s."""
    tangent: Vec
    """Unit tangent of the path at s_near, in the direction of travel."""


def smoothness(v: Vec, context: Context, slope: float) -> float:
    """eq. (7): exp(-C_1 angle(v_prev, v)); 1 while nothing has been executed yet."""
    if norm(context.v_prev) < EPS:
        return 1.0
    return math.exp(-slope * angle(context.v_prev, v))


def directness(v: Vec, context: Context, slope: float) -> float:
    """eq. (8): exp(-C_2 angle(t, v)), t the path's unit tangent."""
    return math.exp(-slope * angle(context.tangent, v))


Factor = Callable[[Vec, Context, float], float]
FACTORS: dict[str, Factor] = {"smoothness": smoothness, "directness": directness}


class Performance:
    """eta_k = sum_i w_i eta_ki / sum_i w_i over the factors (name, weight, slope), eq. (6)."""

    def __init__(self, factors: tuple[tuple[str, float, float], ...]) -> None:
        self.names = tuple(name for name, _, _ in factors)
        self._terms = tuple((FACTORS[name], weight, slope) for name, weight, slope in factors)
        self._total_weight = sum(weight for _, weight, _ in factors)
        self._zeros = (0.0,) * len(factors)

    def __call__(self, v: Vec, context: Context) -> tuple[float, tuple[float, ...]]:
        """(eta, each factor's eta) of command v; all zero for a zero command."""
        if norm(v) < EPS:
            return 0.0, self._zeros
        etas = tuple([fn(v, context, slope) for fn, _, slope in self._terms])
        total = 0.0
        for (_, weight, _), eta in zip(self._terms, etas, strict=True):
            total += weight * eta
        return total / self._total_weight, etas
