"""The law on an ideal kinematic plant (x += v_s dt) with a scripted hand."""

import math

import numpy as np
import pytest

from controller import Circle, LawParams, make_law
from controller.metrics import Trace, trial_metrics

CIRCLE = Circle((0.5, 0.0, 0.4), 0.05)


def scripted_hand(x: np.ndarray, bias: float, ahead: float, push: float = 9.0) -> np.ndarray:
    """Pushes `push` N toward the circle point `ahead` rad further (a pursuit that cuts
    inside), plus a radial bias of `bias` times that push (outward if > 0)."""
    rel = x - CIRCLE.center
    bearing = math.atan2(rel[1], rel[0]) - ahead  # clockwise
    aim = CIRCLE.center + CIRCLE.radius * np.array([math.cos(bearing), math.sin(bearing), 0.0])
    toward = (aim - x) / np.linalg.norm(aim - x)
    radial = rel / np.linalg.norm(rel)
    return push * (toward + bias * radial)


def run(mode: str, bias: float, ahead: float, seconds: float = 25.0) -> Trace:
    law = make_law(mode, LawParams(), CIRCLE)
    x = CIRCLE.point(0.0)
    n = int(seconds / 1e-3)
    rec = {k: np.zeros((n, 3)) for k in ("x", "f", "v_h", "v_s")}
    etas = {k: np.zeros(n) for k in ("eta_h", "eta_r", "eta_s", "eta_exec")}
    for k in range(n):
        f = scripted_hand(x, bias, ahead)
        c = law.step(x, f)
        rec["x"][k], rec["f"][k], rec["v_h"][k], rec["v_s"][k] = x, f, c.v_h, c.v_s
        for name in etas:
            etas[name][k] = getattr(c, name)
        x = x + c.v_s * 1e-3
    return Trace(t=np.arange(n) * 1e-3, **rec, **etas)


# An outward bias with a short look-ahead is not among these: there the 5 Hz low-pass's lag
# adds to the outward drift and shared mode does not beat standalone on RMSPE (docs/controller.md).
@pytest.mark.parametrize(("bias", "ahead"), [(-0.2, 0.4), (-0.2, 0.8), (0.2, 0.8)])
def test_shared_mode_tracks_the_circle_better_than_standalone(bias, ahead):
    alone = trial_metrics(run("standalone", bias, ahead), CIRCLE)
    shared = trial_metrics(run("shared", bias, ahead), CIRCLE)
    assert alone.complete and shared.complete
    assert shared.rmspe < alone.rmspe
    assert alone.disagreement == pytest.approx(0.0, abs=1e-6)
    assert shared.disagreement > 0.0


def test_impedance_mode_pulls_a_biased_hand_back_toward_the_path():
    alone = trial_metrics(run("standalone", -0.2, 0.8), CIRCLE)
    impedance = trial_metrics(run("impedance", -0.2, 0.8), CIRCLE)
    assert impedance.complete
    assert impedance.rmspe < alone.rmspe
