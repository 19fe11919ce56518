"""The study's report: trials.csv, summary.json, the figures and report.md / report.html.

The statistics come from `app.study.statistics`; this module draws the figures and builds the
document from the blocks of `app.study.blocks`, rendered once as Markdown and once as HTML.
Each figure file is named after the paper's figure it reproduces (fig4_... to fig9_...); the
paper's Figs. 1-3 (block diagram, path-follower scheme, setup photograph) have no data.
"""

from __future__ import annotations

import json
import pathlib
from typing import Any

import numpy as np
import pandas as pd

from app.loop.conditions import HANDS
from app.study.blocks import Block, Figure, Heading, Html, Items, Markdown, Paragraph, Table, fmt
from app.study.order_effects import ProtocolData, analyse
from app.study.order_effects import blocks as protocol_blocks
from app.study.statistics import HypothesisTest, hypothesis_tests, mode_summary, trials_frame
from app.study.trials import TrialRecord
from controller import path_from_dict
from controller.params import MODES

CONDITION_CODES = {
    ("dominant", "standalone"): "DA", ("dominant", "shared"): "DS",
    ("dominant", "impedance"): "DI", ("non-dominant", "standalone"): "NA",
    ("non-dominant", "shared"): "NS", ("non-dominant", "impedance"): "NI",
}  # fmt: skip
"""The paper's code of each (hand, mode), in the order of Fig. 4's panels: hand (Dominant /
Non-dominant), mode (stAndalone, Shared, Impedance)."""
FIG7_METRICS = (
    ("eta_exec", "(a) performance eta_exec"), ("exec_directness", "(b) directness of v_s"),
    ("exec_smoothness", "(c) smoothness of v_s"), ("eta_h", "(d) eta_h (human)"),
    ("eta_r", "(e) eta_r (robot)"), ("eta_s", "(f) eta_s (logged shared)"),
)  # fmt: skip
"""The paper's Fig. 7 (a-c: the executed command's performance and its two factors), then the
logged performances it does not show."""
FIG8_METRICS = (
    ("force", "(a) force |f| (N)"), ("rmspe", "(b) RMSPE (%)"),
    ("disagreement", "(c) disagreement (%)"), ("intervention_level", "(d) intervention level (%)"),
    ("command_variation", "(e) command variation (%)"),
    ("completion_time", "(f) completion time (s)"),
)  # fmt: skip
"""The paper's Fig. 8, a-f in its order."""
FIG5_SERIES = (
    ("eta_exec", "eta_exec (executed)"), ("eta_h", "eta_h (human)"), ("eta_s", "eta_s (shared)"),
    ("eta_r", "eta_r (robot)"),
)  # fmt: skip
"""Performance series of Fig. 5, each drawn when the trial's samples hold it."""
SUMMARY_METRICS = ("eta_exec", "eta_s", "eta_h", "eta_r", "rmspe", "force", "disagreement",
                   "intervention_level", "command_variation", "completion_time")  # fmt: skip
"""The rows of the report's table of means per mode."""


def write_report(
    records: list[TrialRecord],
    out: pathlib.Path,
    source: str,
    problems: list[str] | None = None,
    loops: int | None = 4,
    protocol: ProtocolData | None = None,
    left_out: list[str] | None = None,
    ic: str | None = None,
) -> dict[str, Any]:
    """Write trials.csv, summary.json, the figures and report.md / report.html into `out`;
    return the summary. `loops`: the trials' loops (None: each its own); `left_out`: the
    recorded trials not analysed, in words; `ic`: the impedance mode's field (`LawParams.ic`)
    of every trial, None for recorded trials (each has its own parameters). With `protocol`,
    the report adds its order effects and questionnaire (app.study.order_effects)."""
    problems = problems or []
    frame = trials_frame(records)
    frame.to_csv(out / "trials.csv", index=False)
    tests = hypothesis_tests(frame)
    summary = {
        "source": source,
        "ic": ic,
        "trials": len(records),
        "complete_trials": int(frame["complete"].sum()) if len(frame) else 0,
        "problems": problems,
        "left_out": left_out or [],
        "modes": mode_summary(frame),
        "hypotheses": {key: test.as_dict() for key, test in tests.items()},
    }
    section = analyse(records, protocol) if protocol is not None else None
    if section is not None:
        summary["protocol"] = section
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    figures = draw_figures(records, frame, out)
    blocks = document(summary, tests, figures, loops)
    if section is not None:
        blocks += protocol_blocks(section)
    (out / "report.md").write_text(Markdown().render(blocks))
    (out / "report.html").write_text(Html().render(blocks))
    return summary


_TEST_HEAD = ("test", "data", "modes", "statistic", "p", "GG epsilon", "p (GG)",
              "partial eta^2", "generalised eta^2", "p (paper)", *MODES,
              "shared as expected")  # fmt: skip
_GROUPS = (
    ("Hypotheses (the paper's Table 1; H1 on eta_exec, the logged eta_s and eta_h; H3 on the "
     "signed and the absolute gap)",
     lambda t: t.key.startswith("H")),
    ("Shared against standalone and against impedance (the paper's text)",
     lambda t: len(t.modes) == 2 and not t.key.startswith(("H", "spread"))),
    ("Across the three modes (Greenhouse-Geisser corrected)",
     lambda t: len(t.modes) == 3 and not t.key.startswith("spread")),
    ("Variance between modes (performance, completion time, command variation, IL)",
     lambda t: t.key.startswith("spread")),
    ("Intervention level against 100 % (the paper: close to 100 % in every mode)",
     lambda t: len(t.modes) == 1),
)  # fmt: skip
"""Sections of the tests in the report, each with the rule that picks its tests."""


def _test_row(t: HypothesisTest) -> tuple[str, ...]:
    effect = t.anova.first if t.anova else None
    if effect is None:
        statistic = t.note or "-"
    else:
        statistic = f"F({effect.df_effect:g}, {effect.df_error:g}) = {fmt(effect.f)}"
    expected = {True: f"yes ({t.shared_is})", False: f"no (expected {t.shared_is})", None: "-"}
    cells = (effect.p, effect.epsilon, effect.p_corrected, effect.partial_eta_squared,
             effect.generalised_eta_squared) if effect else (None,) * 5  # fmt: skip
    return (t.key, t.data, "/".join(t.modes), statistic, *(fmt(c) for c in cells), t.paper_p,
            *(fmt(t.value(m)) for m in MODES), expected[t.direction_ok])  # fmt: skip


def _reasons(tests: dict[str, HypothesisTest]) -> tuple[str, ...]:
    """One item per (test, reason), naming the tests that share it."""
    keys: dict[tuple[str, str], list[str]] = {}
    for t in tests.values():
        keys.setdefault((t.test, t.why), []).append(t.key)
    return tuple(f"{', '.join(k)}: {test}, because {why}." for (test, why), k in keys.items())


def document(
    summary: dict[str, Any],
    tests: dict[str, HypothesisTest],
    figures: list[Figure],
    loops: int | None,
) -> list[Block]:
    """The report, block by block."""
    each = "each trial's own loops" if loops is None else f"{loops} loops"
    blocks: list[Block] = [
        Heading("Study report", 1),
        Paragraph(f"Source: {summary['source']}."),
        Paragraph(
            f"Impedance mode (IC): the {summary['ic']} field (docs/controller.md)."
            if summary["ic"] is not None
            else "Impedance mode (IC): each recorded trial's own field (its parameters' ic)."
        ),
        Paragraph(f"{summary['trials']} trials, {summary['complete_trials']} complete "
                  f"({each}, the first discarded). Statistics use complete trials only."),
    ]  # fmt: skip
    if summary["left_out"]:
        blocks += [Paragraph("Left out (not selected):"), Items(tuple(summary["left_out"]))]
    if summary["problems"]:
        blocks += [Paragraph("Missing or incomplete:"), Items(tuple(summary["problems"]))]
    blocks += [Paragraph(t.warning, warning=True) for t in tests.values() if t.warning]
    rows = []
    for metric in SUMMARY_METRICS:
        stats = [summary["modes"][mode].get(metric, {}) for mode in MODES]
        cells = (f"{fmt(s.get('mean'))} ± {fmt(s.get('std'))}" for s in stats)
        rows.append((metric, *cells))
    blocks += [Heading("Metrics per mode (mean ± std over complete trials)"),
               Table(("metric", *MODES), tuple(rows))]  # fmt: skip
    for title, chosen in _GROUPS:
        picked = sorted((t for t in tests.values() if chosen(t)), key=lambda t: t.key)
        if picked:
            blocks += [Heading(title), Table(_TEST_HEAD, tuple(_test_row(t) for t in picked))]
    blocks += [
        Paragraph(
            "Columns: the mode effect's F and uncorrected p; the Greenhouse-Geisser epsilon "
            "and p (1 and the same p for two modes, where sphericity always holds); partial "
            "and generalised eta squared of the mode effect; each mode's mean of the tested "
            "values (a test of variance: the variance of the trials). A small p with the wrong "
            "direction does not support the paper's claim."
        ),
        Heading("Which test, and why"),
        Items(_reasons(tests)),
        Heading("Figures"),
        Paragraph(
            "Numbered as the paper's figures they reproduce; its Figs. 1-3 (block diagram, "
            "path-follower scheme, experimental setup) are drawings and a photograph."
        ),
        *figures,
    ]
    return blocks


def draw_figures(
    records: list[TrialRecord], frame: pd.DataFrame, out: pathlib.Path
) -> list[Figure]:
    """Draw the paper's Figs. 4-9 from the records into `out`, in the paper's order; a figure
    without the trials it needs is left out."""
    import matplotlib

    matplotlib.use("Agg")
    done = frame[frame["complete"]] if len(frame) else frame
    by = {(r.volunteer, r.hand, r.mode): r for r in records}
    volunteers = sorted({r.volunteer for r in records})
    figures = [_paths_figure(who, by, out) for who in volunteers]
    example = next((v for v in volunteers
                    if all((v, "non-dominant", m) in by for m in MODES)), None)  # fmt: skip
    if example is not None:
        trials = [by[(example, "non-dominant", m)] for m in MODES]
        figures += [_performance_series(example, trials, out),
                    _force_disagreement_series(example, trials, out)]  # fmt: skip
    figures += [
        _boxplots(7, "fig7_performance_factors.png", done, FIG7_METRICS, out,
                  "Performance of the executed command per mode and hand, (a) eta_exec, (b) "
                  "its directness and (c) smoothness (the paper's 'shared performance factors "
                  "comparison'), then the logged (d) eta_h, (e) eta_r and (f) eta_s."),
        _boxplots(8, "fig8_metrics.png", done, FIG8_METRICS, out,
                  "Average test performance per mode and hand: (a) force, (b) RMSPE, (c) "
                  "disagreement, (d) intervention level, (e) command variation, (f) completion "
                  "time."),
        _histograms(records, out),
    ]  # fmt: skip
    return figures


def _save(fig: Any, out: pathlib.Path, file: str, dpi: int = 90) -> None:
    import matplotlib.pyplot as plt

    fig.savefig(out / file, dpi=dpi)
    plt.close(fig)


def _boxplots(
    number: int,
    file: str,
    done: pd.DataFrame,
    metrics: tuple[tuple[str, str], ...],
    out: pathlib.Path,
    caption: str,
) -> Figure:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    for ax, (metric, label) in zip(axes.flat, metrics, strict=True):
        data, positions, colours = [], [], []
        for i, mode in enumerate(MODES):
            for j, hand in enumerate(HANDS):
                values = np.array([])
                if metric in done:
                    part = done[(done["mode"] == mode) & (done["hand"] == hand)][metric]
                    values = part.astype(float).dropna().to_numpy()
                data.append(values if len(values) else np.array([np.nan]))
                positions.append(3 * i + j)
                colours.append("#4c72b0" if j == 0 else "#dd8452")
        parts = ax.boxplot(data, positions=positions, widths=0.8, patch_artist=True)
        for patch, colour in zip(parts["boxes"], colours, strict=True):
            patch.set_facecolor(colour)
        ax.set_xticks([3 * i + 0.5 for i in range(len(MODES))], MODES)
        ax.set_title(label)
        ax.grid(axis="y", alpha=0.3)
    axes.flat[0].legend(parts["boxes"][:2], list(HANDS))
    _save(fig, out, file)
    return Figure(number, file, caption)


def _paths_figure(
    who: str, by: dict[tuple[str, str, str], TrialRecord], out: pathlib.Path
) -> Figure:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 8), constrained_layout=True)
    for ax, ((hand, mode), code) in zip(axes.flat, CONDITION_CODES.items(), strict=True):
        record = by.get((who, hand, mode))
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if record is None:
            ax.set_title(f"{code}: no trial")
            continue
        path = path_from_dict(record.path)
        ring = np.array([path.point(s) for s in np.linspace(0.0, 1.0, 200)])
        ax.plot(ring[:, 0], ring[:, 1], "k--", lw=1, label="target")
        s = record.samples
        analysed = s["analysed"] > 0
        ax.plot(s["x"][~analysed], s["y"][~analysed], color="0.7", lw=1, label="training loop")
        ax.plot(s["x"][analysed], s["y"][analysed], color="#c44e52", lw=1, label="analysed")
        m = record.metrics
        ax.set_title(f"{code}: RMSPE {m.rmspe:.1f} %, eta_exec {m.eta_exec:.3f}")
        ax.legend(fontsize=8)
    file = f"fig4_paths_{who}.png"
    _save(fig, out, file)
    return Figure(4, file, f"Paths in the XY plane of volunteer {who}: DA, DS, DI, NA, NS, NI.")


def _series_panel(ax: Any, record: TrialRecord, series: tuple[tuple[str, str], ...]) -> None:
    """Each of `series` present in the record's samples over time; the samples outside the
    analysed loops (the training loop) shaded."""
    s = record.samples
    for key, label in series:
        if key in s:
            ax.plot(s["t"], s[key], lw=0.8, label=label)
    ax.fill_between(s["t"], 0.0, 1.0, where=s["analysed"] == 0, color="0.9", lw=0,
                    transform=ax.get_xaxis_transform(), label="not analysed")  # fmt: skip
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)


def _performance_series(who: str, trials: list[TrialRecord], out: pathlib.Path) -> Figure:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4), sharey=True, constrained_layout=True)
    for ax, record, letter in zip(axes, trials, "abc", strict=True):
        _series_panel(ax, record, FIG5_SERIES)
        ax.set_title(f"({letter}) {record.mode}")
    axes[0].set_ylabel("performance")
    axes[0].legend(fontsize=8)
    file = f"fig5_performance_{who}.png"
    _save(fig, out, file)
    shown = ", ".join(k for k, _ in FIG5_SERIES if k in trials[0].samples)
    return Figure(5, file, f"Performance ({shown}) over time, non-dominant hand of volunteer "
                  f"{who}: (a) standalone, (b) shared, (c) impedance.")  # fmt: skip


def _force_disagreement_series(who: str, trials: list[TrialRecord], out: pathlib.Path) -> Figure:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 7), sharey="row", constrained_layout=True)
    for col, record in enumerate(trials):
        for row, (key, label) in enumerate((("force", "|f| (N)"), ("disagreement", "(%)"))):
            ax = axes[row, col]
            _series_panel(ax, record, ((key, key),))
            ax.set_title(f"({'abcdef'[3 * row + col]}) {record.mode}: {key}")
            ax.set_ylabel(label)
    file = f"fig6_force_disagreement_{who}.png"
    _save(fig, out, file)
    return Figure(6, file, f"Force (top, a-c) and disagreement (bottom, d-f) over time, "
                  f"non-dominant hand of volunteer {who}, in standalone, shared and impedance "
                  "modes. Standalone has no disagreement by construction.")  # fmt: skip


def _histograms(records: list[TrialRecord], out: pathlib.Path) -> Figure:
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    pairs = (
        ("force", "eta_exec", "force |f| (N)", "performance eta_exec"),
        ("force", "disagreement", "force |f| (N)", "disagreement (%)"),
        ("disagreement", "eta_exec", "disagreement (%)", "performance eta_exec"),
    )
    fig, axes = plt.subplots(3, 3, figsize=(13, 11), constrained_layout=True)
    for row, mode in enumerate(MODES):
        chosen = [r.samples for r in records if r.mode == mode]
        for col, (a, b, label_a, label_b) in enumerate(pairs):
            ax = axes[row, col]
            ax.set_title(f"({'abcdefghi'[3 * row + col]}) {mode}")
            ax.set_xlabel(label_a)
            ax.set_ylabel(label_b)
            if not chosen:
                continue
            keep = np.concatenate([s["analysed"] > 0 for s in chosen])
            xa = np.concatenate([s[a] for s in chosen])[keep]
            xb = np.concatenate([s[b] for s in chosen])[keep]
            finite = np.isfinite(xa) & np.isfinite(xb)
            if mode == "standalone" and "disagreement" in (a, b):
                # The paper's footnote: no disagreement in standalone, so a 1-D histogram.
                other, label = (xa, label_a) if b == "disagreement" else (xb, label_b)
                ax.hist(other[np.isfinite(other)], bins=60, color="#4c72b0")
                ax.set_xlabel(label)
                ax.set_ylabel("samples")
            elif np.any(finite):
                ax.hist2d(xa[finite], xb[finite], bins=60, norm=LogNorm(), cmap="viridis")
    file = "fig9_histograms.png"
    _save(fig, out, file, dpi=80)
    caption = (
        "2-D histograms of per-sample values (100 Hz, analysed loops, all volunteers): force vs "
        "performance, force vs disagreement, disagreement vs performance; rows standalone, "
        "shared, impedance. Standalone has no disagreement by construction, so (b) and (c) are "
        "1-D histograms of force and of performance, as in the paper's footnote."
    )
    return Figure(9, file, caption)
