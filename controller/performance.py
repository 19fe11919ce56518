"""Local performance of a command, Sec. 2.3, eqs. (6)-(8).

Each factor is a small pure function `(v, context, slope) -> eta in [0, 1]`; the set is open
(the paper names safety as future work): register one in `FACTORS` and give it a weight and slope.
The total is the weighted mean of the factors, eq. (6). A command of norm < EPS has eta = 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from controller.vec import EPS, Vec, angle, norm


@dataclass(slots=True)
class Context:
    """What the factors may look at: the previously executed command and the path tangent."""

    v_prev: Vec
    """The v_s sent at the previous step (after filter and saturation), m/s."""
    tangent: Vec
    """Unit tangent of the path at s_near, in the direction of travel."""
    moving: bool = field(init=False)
    """|v_prev| >= EPS: something was executed (once per step, not once per factor call)."""

    def __post_init__(self) -> None:
        self.moving = norm(self.v_prev) >= EPS


def smoothness(v: Vec, context: Context, slope: float) -> float:
    """eq. (7): exp(-C_1 angle(v_prev, v)); 1 while nothing has been executed yet."""
    if not context.moving:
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
        total = sum(weight for _, weight, _ in factors)
        # weights normalised once: eta_k is then a plain weighted sum
        self._terms = tuple(
            (FACTORS[name], weight / total, slope) for name, weight, slope in factors
        )
        self._zeros = (0.0,) * len(factors)

    def __call__(self, v: Vec, context: Context) -> tuple[float, tuple[float, ...]]:
        """(eta, each factor's eta) of command v; all zero for a zero command."""
        if norm(v) < EPS:
            return 0.0, self._zeros
        etas = []
        total = 0.0
        for fn, weight, slope in self._terms:
            eta = fn(v, context, slope)
            etas.append(eta)
            total += weight * eta
        # a weighted mean of values in [0, 1]; min() only removes the last bit of rounding
        return min(total, 1.0), tuple(etas)
