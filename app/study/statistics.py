"""The study's statistics: the trials as a table, each mode's mean and spread, and the tests the
paper reports (its Table 1, H1-H5 and H3', and the comparisons its text gives), each with an
effect size and, across three modes, a Greenhouse-Geisser correction.

Every test is a repeated-measures ANOVA (`rm_anova`): every volunteer did every mode with both
hands, so the test removes between-person differences. A test of means takes one value per trial;
a test of spread takes each trial's absolute deviation from its mode's median (Brown-Forsythe's
transform) and runs the same ANOVA on it, so that spread is also compared within people. Only
complete trials count, and a volunteer enters a test only with every cell it needs.
See docs/study.md, "Statistics".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
import pandas as pd

from app.loop.conditions import HANDS
from app.study.trials import TrialRecord
from controller.params import MODES, Mode

PAPER_TABLE1 = {"H1": 0.0143, "H2": 0.0423, "H3": 0.848, "H3'": 0.0421, "H4": 0.0347, "H5": 0.0395}
"""The paper's ANOVA p-values (Table 1)."""
MODE_CODES: dict[Mode, str] = {"standalone": "SA", "shared": "SC", "impedance": "IC"}
"""The paper's names of the modes in its text: standalone, SC (shared), IC (impedance)."""
H3_MIN_SELECTED = 3
"""Fewer volunteers than this in H3' make its test too small to read: the report warns."""
_NOT_METRICS = {"volunteer", "hand", "mode", "status", "complete", "loops_completed", "loop_times"}
_SA_SC: tuple[Mode, ...] = ("standalone", "shared")
_SC_IC: tuple[Mode, ...] = ("shared", "impedance")

Better = Literal["higher", "lower"]
"""The paper's expectation of shared mode against the other mode of a two-mode test."""
_SPREAD_SETS: tuple[tuple[tuple[Mode, ...], Better | None], ...] = (
    (_SA_SC, "lower"), (_SC_IC, "lower"), (MODES, None),
)  # fmt: skip
"""The modes whose spreads are compared, and what the paper expects of shared: less spread
than standalone ("a decrease in variance was expected") and than IC ("completion time
significantly increases in variation")."""


def trials_frame(records: Sequence[TrialRecord]) -> pd.DataFrame:
    """One row per trial: volunteer, hand, mode, status, duration, then every metric of
    `TrialMetrics.as_dict()` (loop_times as ';'-separated seconds), and `complete`."""
    rows = []
    for r in records:
        times = ";".join(f"{t:.3f}" for t in r.metrics.loop_times)
        rows.append({"volunteer": r.volunteer, "hand": r.hand, "mode": r.mode,
                     "status": r.status, "duration": r.duration, **r.metrics.as_dict(),
                     "loop_times": times})  # fmt: skip
    frame = pd.DataFrame(rows)
    if len(frame):
        frame["complete"] = [r.complete for r in records]
    return frame


def mode_summary(frame: pd.DataFrame) -> dict[str, dict[str, dict[str, float | int | None]]]:
    """{mode: {metric: {"mean", "std", "n"}}} over complete trials (std with ddof = 1)."""
    done = frame[frame["complete"]] if len(frame) else frame
    names = [c for c in frame.columns if c not in _NOT_METRICS and c != "duration"]
    out: dict[str, dict[str, dict[str, float | int | None]]] = {}
    for mode in MODES:
        part = done[done["mode"] == mode] if len(done) else done
        out[mode] = {}
        for name in names:
            values = part[name].astype(float).dropna() if len(part) else pd.Series(dtype=float)
            out[mode][name] = {
                "mean": finite(values.mean()) if len(values) else None,
                "std": finite(values.std(ddof=1)) if len(values) > 1 else None,
                "n": int(len(values)),
            }
    return out


def finite(value: Any) -> float | None:
    """`value` as a float, or None when it is NaN or infinite (JSON has neither)."""
    number = float(value)
    return number if math.isfinite(number) else None


@dataclass(frozen=True, slots=True)
class Effect:
    """One within-subject effect of a repeated-measures ANOVA."""

    f: float
    """F = (SS_effect / df_effect) / (SS_error / df_error); inf when the error is zero."""
    df_effect: float
    df_error: float
    p: float
    """Uncorrected p-value, P(F(df_effect, df_error) > f)."""
    partial_eta_squared: float
    """SS_effect / (SS_effect + SS_error), in [0, 1]."""
    generalised_eta_squared: float
    """SS_effect / (SS_effect + SS_subjects + every error term's SS), in [0, 1] (Olejnik and
    Algina 2003, Bakeman 2005): comparable across designs, unlike the partial one."""
    epsilon: float
    """Greenhouse-Geisser epsilon, in [1 / df_effect, 1]; exactly 1 when df_effect is 1."""
    p_corrected: float
    """P(F(epsilon df_effect, epsilon df_error) > f): the p-value without assuming sphericity."""


@dataclass(frozen=True, slots=True)
class RMAnova:
    """A repeated-measures ANOVA with one or two within-subject factors."""

    first: Effect
    """The first factor (the study's mode)."""
    second: Effect | None
    """The second factor (the hand), None in a one-factor design."""
    interaction: Effect | None
    """first x second, None in a one-factor design."""
    subjects: int


def contrasts(levels: int) -> np.ndarray:
    """(levels, levels - 1) orthonormal contrasts: unit columns, orthogonal to each other and
    to the constant."""
    basis = np.column_stack([np.ones(levels), np.eye(levels)[:, : levels - 1]])
    q, _ = np.linalg.qr(basis)
    return q[:, 1:]


def greenhouse_geisser(scores: np.ndarray) -> float:
    """Greenhouse-Geisser epsilon of (subjects, k) orthonormal-contrast scores of one effect:
    tr(S)^2 / (k tr(S^2)), S their covariance; 1 when S is zero (nothing to correct)."""
    centred = scores - scores.mean(axis=0)
    cov = centred.T @ centred / (len(scores) - 1)
    trace = float(np.trace(cov))
    if trace == 0.0:
        return 1.0
    return trace**2 / (cov.shape[0] * float(np.sum(cov * cov)))


def rm_anova(y: np.ndarray) -> RMAnova:
    """Repeated-measures ANOVA of a balanced array y (subjects, levels) or (subjects, levels,
    levels): each effect from its orthonormal-contrast scores z (subjects, df), SS_effect =
    n |mean z|^2, SS_error = sum |z - mean z|^2, the Greenhouse-Geisser epsilon from cov(z)."""
    from scipy import stats

    y = np.asarray(y, dtype=float)
    if y.ndim not in (2, 3):
        raise ValueError(f"y has {y.ndim} dimensions; expected 2 or 3 (subjects, levels...)")
    n, levels = y.shape[0], y.shape[1:]
    if n < 2 or min(levels) < 2:
        raise ValueError(f"y has shape {y.shape}; expected >= 2 subjects and >= 2 levels")
    flat = y.reshape(n, -1)
    ss_subjects = flat.shape[1] * float(np.sum((flat.mean(axis=1) - flat.mean()) ** 2))
    factors = [(0,), (1,), (0, 1)] if len(levels) == 2 else [(0,)]
    scores = []
    for effect in factors:
        matrix = np.ones((1, 1))
        for i, k in enumerate(levels):
            part = contrasts(k) if i in effect else np.full((k, 1), 1.0 / math.sqrt(k))
            matrix = np.kron(matrix, part)
        scores.append(flat @ matrix)
    sums = [(n * float(np.sum(z.mean(axis=0) ** 2)), float(np.sum((z - z.mean(axis=0)) ** 2)))
            for z in scores]  # fmt: skip
    errors = sum(error for _, error in sums)
    effects = []
    for z, (ss, error) in zip(scores, sums, strict=True):
        df, df_error = z.shape[1], z.shape[1] * (n - 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.float64(ss / df) / np.float64(error / df_error)
        epsilon = greenhouse_geisser(z)
        effects.append(Effect(
            f=float(f), df_effect=float(df), df_error=float(df_error),
            p=float(stats.f.sf(f, df, df_error)),
            partial_eta_squared=_ratio(ss, ss + error),
            generalised_eta_squared=_ratio(ss, ss + ss_subjects + errors),
            epsilon=epsilon,
            p_corrected=float(stats.f.sf(f, epsilon * df, epsilon * df_error)),
        ))  # fmt: skip
    if len(effects) == 1:
        return RMAnova(effects[0], None, None, n)
    return RMAnova(effects[0], effects[1], effects[2], n)


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0.0 else math.nan


@dataclass(frozen=True, slots=True)
class Comparison:
    """A test of one metric between modes, of its mean or of its spread."""

    metric: str
    """The trials.csv column tested."""
    data: str
    """What the metric is, in words."""
    modes: tuple[Mode, ...]
    spread: bool = False
    """Test the spread (absolute deviations from each mode's median), not the mean."""
    shared_is: Better | None = None
    """The paper's expectation of shared against the other mode; None for three modes."""
    paper: str = "not reported"
    """The paper's p-value, as it prints it ('0.0143', '<0.01')."""
    name: str = ""
    """The key in summary.json; empty: derived from spread, modes and metric."""

    @property
    def key(self) -> str:
        codes = "-".join(MODE_CODES[m] for m in self.modes)
        return self.name or f"{'spread ' if self.spread else ''}{codes} {self.metric}"


COMPARISONS: tuple[Comparison, ...] = (
    Comparison("eta_exec", "user performance (eta_exec)", _SA_SC, False, "higher", "0.0143", "H1"),
    Comparison("eta_s", "user performance (logged eta_s)", _SA_SC, False, "higher", "0.0143",
               "H1 eta_s"),
    Comparison("eta_h", "the human command's performance (eta_h)", _SA_SC, False, "higher",
               "0.0143", "H1 eta_h"),
    Comparison("eta_exec", "global performance (eta_exec), as the text names it", _SA_SC, False,
               "higher", "0.0319"),
    Comparison("rmspe", "average RMSPE", _SA_SC, False, "lower", "0.0423", "H2"),
    Comparison("rmspe", "RMSPE variance", _SA_SC, True, "lower", "0.0347", "H4"),
    Comparison("command_variation", "command variation", _SA_SC, False, "lower", "0.0395", "H5"),
    Comparison("command_variation", "command variation variance", _SA_SC, True, "lower"),
    Comparison("intervention_level", "intervention level variance", _SA_SC, True, "higher"),
    Comparison("exec_smoothness", "smoothness of v_s", _SA_SC, False, "higher", "<0.01"),
    Comparison("eta_exec", "performance (eta_exec)", _SC_IC, False, "higher", "<0.01"),
    Comparison("exec_smoothness", "smoothness of v_s", _SC_IC, False, "higher", "0.025"),
    Comparison("force", "force |f|", _SC_IC, False, "lower"),
    Comparison("disagreement", "disagreement", _SC_IC, False, "lower"),
    Comparison("completion_time", "completion time", _SC_IC, False, "lower"),
    *(Comparison(metric, data, MODES) for metric, data in (
        ("eta_exec", "performance (eta_exec)"), ("exec_smoothness", "smoothness of v_s"),
        ("rmspe", "RMSPE"), ("force", "force |f|"), ("disagreement", "disagreement"),
        ("completion_time", "completion time"),
    )),
    *(Comparison(metric, f"{data} variance", modes, True, better)
      for metric, data in (("eta_exec", "performance (eta_exec)"),
                           ("completion_time", "completion time"))
      for modes, better in _SPREAD_SETS),
)  # fmt: skip
"""Every test but H3 and H3' and IL against 100 %: Table 1's H1, H2, H4, H5 (and H1 on the
logged eta_s and on eta_h), the comparisons of the paper's text (SA-SC, with its global
performance, and SC-IC), each metric across the three modes, and the variance of performance,
completion time, command variation ("variance is lower in SC mode") and intervention level
("increase in variance in Intervention Level") between modes."""
IL_FULL = 100.0
"""The intervention level the paper expects of a system that moves only on a human command
("IL should be 100 %"; "in average, it is close to 100 % in all cases")."""

_RM_TWO = "repeated-measures ANOVA, within mode x hand, subject volunteer; the mode effect"
_RM_ONE = "repeated-measures ANOVA, within mode, subject volunteer (F = t^2 of the paired t-test)"
_WHY_MEAN = (
    "within-subject design: each volunteer did every mode with both hands, so the "
    "repeated-measures ANOVA removes between-person differences"
)
_WHY_SPREAD = (
    "a hypothesis on spread, not on means: Brown-Forsythe's transform (|x - median of the "
    "mode|, robust to skew) then the same repeated-measures ANOVA, so spread is compared "
    "within people rather than between independent groups"
)
_WHY_DELTA = "one value per volunteer and mode, so a one-way repeated-measures ANOVA over mode"
_WHY_ABS_DELTA = (
    "the claim is about the size of the gap between the hands (SC 'equalizes performance "
    "between left/right hands'), not its sign: |delta| per volunteer and mode, then the same "
    "one-way repeated-measures ANOVA"
)
_ONE_SAMPLE = "one-sample t-test against 100 % (F = t^2), subject volunteer (mean of the hands)"
_WHY_IL = (
    "the paper expects IL of 100 % (the system moves only on a human command) and finds it "
    "close to 100 % in every mode: each volunteer's IL in the mode against that constant"
)
_WHY_TERCILE = (
    "the paper's restriction to people whose hands differ most. The selection uses the "
    "standalone delta itself, one of the two compared values: volunteers picked for a large "
    "standalone delta will on average show a smaller one in any second measurement (regression "
    "to the mean), so this test is biased toward confirming H3'"
)


@dataclass(frozen=True, slots=True)
class HypothesisTest:
    """One test of the report: what it compares, how and why, its outcome, and the paper's
    p-value for it."""

    key: str
    data: str
    test: str
    why: str
    modes: tuple[Mode, ...]
    values: tuple[float | None, ...]
    """Per mode of `modes`: the mean of the tested values (a test of spread: their variance)."""
    n_subjects: int
    anova: RMAnova | None
    """None when the test cannot be computed; `note` says why."""
    shared_is: Better | None = None
    paper_p: str = "not reported"
    note: str | None = None
    volunteers: tuple[str, ...] | None = None
    """The volunteers tested (H3, H3')."""
    warning: str | None = None
    """Printed in the report above the tables (H3' on fewer than 3 volunteers)."""

    @property
    def direction_ok(self) -> bool | None:
        """Whether shared is `shared_is` than the other mode; None without a direction."""
        shared, other = self.value("shared"), self._other()
        if self.shared_is is None or shared is None or other is None:
            return None
        return shared > other if self.shared_is == "higher" else shared < other

    def value(self, mode: Mode) -> float | None:
        return self.values[self.modes.index(mode)] if mode in self.modes else None

    def _other(self) -> float | None:
        others = [m for m in self.modes if m != "shared"]
        return self.value(others[0]) if len(others) == 1 else None

    @property
    def paper_p_value(self) -> float | None:
        """The paper's p-value as a number, when it prints one ('<0.01' is not)."""
        try:
            return float(self.paper_p)
        except ValueError:
            return None

    def as_dict(self) -> dict[str, Any]:
        """JSON form, in summary.json's `hypotheses`."""
        mode = self.anova.first if self.anova else None
        hand = self.anova.second if self.anova else None
        interaction = self.anova.interaction if self.anova else None
        return {
            "data": self.data,
            "factor": "/".join(self.modes),
            "test": self.test,
            "why": self.why,
            "statistic_name": "F",
            "statistic": finite(mode.f) if mode else None,
            "df": [mode.df_effect, mode.df_error] if mode else None,
            "p_value": finite(mode.p) if mode else None,
            "partial_eta_squared": finite(mode.partial_eta_squared) if mode else None,
            "generalised_eta_squared": finite(mode.generalised_eta_squared) if mode else None,
            "gg_epsilon": finite(mode.epsilon) if mode else None,
            "gg_p_value": finite(mode.p_corrected) if mode else None,
            "hand_p_value": finite(hand.p) if hand else None,
            "interaction_p_value": finite(interaction.p) if interaction else None,
            "n_subjects": self.n_subjects,
            **{m: self.value(m) for m in MODES},
            "shared_is": self.shared_is,
            "direction_ok": self.direction_ok,
            "paper_p_value": self.paper_p_value,
            "paper_p": self.paper_p,
            "volunteers": list(self.volunteers) if self.volunteers is not None else None,
            "note": self.note,
            "warning": self.warning,
        }


def hypothesis_tests(frame: pd.DataFrame) -> dict[str, HypothesisTest]:
    """Every test, keyed as in summary.json: Table 1's H1-H5 and H3' first, in its order, then
    the rest of `COMPARISONS`."""
    if not len(frame):
        return {}
    out = {c.key: _compare(frame, c) for c in COMPARISONS}
    delta = _delta_hand(frame)
    out["H3"] = _delta_test("H3", delta, "all volunteers")
    chosen, note = _upper_tercile(delta)
    h3 = _delta_test("H3'", chosen, note, _WHY_TERCILE)
    if h3.n_subjects < H3_MIN_SELECTED:
        warning = (f"H3' selects {h3.n_subjects} volunteer(s), fewer than {H3_MIN_SELECTED}: "
                   "its test says almost nothing")  # fmt: skip
        h3 = replace(h3, warning=warning)
    out["H3'"] = h3
    size = delta.assign(delta=delta["delta"].abs())
    out["H3 |delta|"] = _delta_test("H3 |delta|", size, "all volunteers", _WHY_ABS_DELTA, "|delta|")
    chosen_size = size[size["volunteer"].isin(chosen["volunteer"])]
    out["H3' |delta|"] = replace(
        _delta_test("H3' |delta|", chosen_size, note, _WHY_ABS_DELTA, "|delta|"), warning=None
    )
    for mode in MODES:
        test = _against_full(frame, mode)
        out[test.key] = test
    first = {key: out.pop(key) for key in PAPER_TABLE1}
    return {**first, **out}


def _against_full(frame: pd.DataFrame, mode: Mode) -> HypothesisTest:
    """Intervention level in `mode` against IL_FULL: each volunteer's mean over the hands,
    as a two-level design (the volunteer's IL, the constant) whose F is the t^2 of the
    one-sample t-test."""
    data = _complete_cells(frame, (mode,), "intervention_level")
    per = data.groupby("volunteer")["intervention_level"].mean()
    values = (_mean(per),)
    n = len(per)
    key = f"IL {MODE_CODES[mode]} vs 100 %"
    what = f"intervention level against {IL_FULL:g} %"
    if n < 2:
        anova, note = None, "fewer than 2 volunteers with every cell"
    elif float(per.std()) == 0.0:
        anova, note = None, "intervention_level does not vary"
    else:
        pairs = np.column_stack([per.to_numpy(dtype=float), np.full(n, IL_FULL)])
        anova, note = rm_anova(pairs), None
    return HypothesisTest(
        key=key, data=what, test=_ONE_SAMPLE, why=_WHY_IL, modes=(mode,), values=values,
        n_subjects=n, anova=anova, paper_p="not reported", note=note,
    )  # fmt: skip


def _complete_cells(frame: pd.DataFrame, modes: tuple[Mode, ...], value: str) -> pd.DataFrame:
    """Rows of complete trials in `modes` for volunteers who have every (mode, hand) cell (none
    when `value` is not a column)."""
    if value not in frame:
        frame = frame.assign(**{value: math.nan})
    part = frame[frame["complete"] & frame["mode"].isin(modes)].dropna(subset=[value])
    counts = part.groupby("volunteer").size()
    full = counts[counts == len(HANDS) * len(modes)].index
    return part[part["volunteer"].isin(full)]


def _cube(data: pd.DataFrame, value: str, modes: tuple[Mode, ...]) -> np.ndarray:
    """(volunteers, modes, hands) array of `value`."""
    wide = data.pivot_table(index="volunteer", columns=["mode", "hand"], values=value)
    wide = wide.reindex(columns=pd.MultiIndex.from_product([list(modes), list(HANDS)]))
    return wide.to_numpy(dtype=float).reshape(len(wide), len(modes), len(HANDS))


def _compare(frame: pd.DataFrame, c: Comparison) -> HypothesisTest:
    data = _complete_cells(frame, c.modes, c.metric)
    if c.spread:
        median = data.groupby("mode")[c.metric].transform("median")
        values = tuple(_variance(data[data["mode"] == m][c.metric]) for m in c.modes)
        data = data.assign(**{c.metric: (data[c.metric] - median).abs()})
    else:
        values = tuple(_mean(data[data["mode"] == m][c.metric]) for m in c.modes)
    anova, n, note = _anova(data, c.metric, lambda d: _cube(d, c.metric, c.modes))
    return HypothesisTest(
        key=c.key, data=c.data, test=_RM_TWO, why=_WHY_SPREAD if c.spread else _WHY_MEAN,
        modes=c.modes, values=values, n_subjects=n, anova=anova, shared_is=c.shared_is,
        paper_p=c.paper, note=note,
    )  # fmt: skip


def _anova(
    data: pd.DataFrame, value: str, cube: Callable[[pd.DataFrame], np.ndarray]
) -> tuple[RMAnova | None, int, str | None]:
    n = int(data["volunteer"].nunique())
    if n < 2:
        return None, n, "fewer than 2 volunteers with every cell"
    if float(data[value].std()) == 0.0:
        return None, n, f"{value} does not vary"
    return rm_anova(cube(data)), n, None


def _mean(values: pd.Series) -> float | None:
    return finite(values.mean()) if len(values) else None


def _variance(values: pd.Series) -> float | None:
    return finite(values.var(ddof=1)) if len(values) > 1 else None


def _delta_hand(frame: pd.DataFrame) -> pd.DataFrame:
    """delta eta_hand = eta_exec(dominant) - eta_exec(non-dominant) per volunteer and mode
    (standalone, shared): long format."""
    data = _complete_cells(frame, _SA_SC, "eta_exec")
    if data.empty:
        return pd.DataFrame({"volunteer": [], "mode": [], "delta": []})
    wide = data.pivot_table(index=["volunteer", "mode"], columns="hand", values="eta_exec")
    wide = wide.reset_index()
    wide["delta"] = wide["dominant"] - wide["non-dominant"]
    return wide[["volunteer", "mode", "delta"]]


def _upper_tercile(delta: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    alone = delta[delta["mode"] == "standalone"].set_index("volunteer")["delta"]
    if alone.empty:
        return delta, "upper tercile: no volunteers"
    cut = float(np.quantile(alone, 2.0 / 3.0))
    chosen = alone[alone >= cut].index
    note = f"upper tercile of the standalone delta, >= {cut:.4f}: {len(chosen)} volunteers"
    return delta[delta["volunteer"].isin(chosen)], note


def _delta_test(
    key: str, delta: pd.DataFrame, chosen: str, why: str = _WHY_DELTA, what: str = "delta"
) -> HypothesisTest:
    def cube(d: pd.DataFrame) -> np.ndarray:
        wide = d.pivot_table(index="volunteer", columns="mode", values="delta")
        return wide.reindex(columns=list(_SA_SC)).to_numpy(dtype=float)

    anova, n, note = _anova(delta, "delta", cube)
    values = tuple(_mean(delta[delta["mode"] == m]["delta"]) for m in _SA_SC)
    return HypothesisTest(
        key=key, data=f"{what} eta_hand per user ({chosen})", test=_RM_ONE, why=why,
        modes=_SA_SC, values=values, n_subjects=n, anova=anova, shared_is="lower",
        paper_p=str(PAPER_TABLE1[key.split()[0]]), note=note,
        volunteers=tuple(sorted(delta["volunteer"].unique().tolist())),
    )  # fmt: skip
