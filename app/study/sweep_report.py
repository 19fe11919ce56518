"""A sweep's statistics and report: one summary row per cell (every hypothesis's statistic, p
and effect size, from `app.study.statistics.hypothesis_tests` on the cell's trials, and whether
each of the paper's directions holds, `app.study.directions`), then report.md / report.html with
the robustness map (the share of cells in which each direction holds, as a table and one heatmap
of directions x configurations), a heatmap per hypothesis over two swept axes (a line plot for
one) and the region where shared beats each other mode.

"Shared beats X" in a cell: shared's mean RMSPE is lower than X's, and a repeated-measures ANOVA
of the two modes x hands over the volunteers with all four trials complete gives p < ALPHA.

Column names are identifiers (`app.study.sweep_store.column_name`): `mean_rmspe_shared`,
`H1_p`, `H3p_effect` (H3'), `SA_SC_eta_exec_statistic`, `beats_standalone_margin`.
"""

from __future__ import annotations

import itertools
import math
import pathlib
from typing import Any

import numpy as np
import pandas as pd

from app.loop.conditions import HANDS
from app.study.blocks import Block, Figure, Heading, Html, Items, Markdown, Paragraph, Table, fmt
from app.study.directions import DIRECTIONS, Tests, directions_held
from app.study.grid import SEED, Cell
from app.study.statistics import PAPER_TABLE1, finite, hypothesis_tests, rm_anova
from app.study.sweep_store import column_name
from controller.params import MODES

ALPHA = 0.05
"""p below which a cell's difference counts as shown."""
BEATS_METRIC = "rmspe"
"""The metric of "shared beats X": RMSPE (%), lower is better."""
OTHERS = ("standalone", "impedance")
MAX_PANELS = 12
"""Most panels a per-hypothesis figure draws (one per combination of the axes after the first
two)."""
MEAN_METRICS = ("rmspe", "eta_exec", "force", "disagreement", "completion_time")
"""Metrics whose per-mode means each cell's summary keeps."""


def cell_summary(cell: Cell, frame: pd.DataFrame) -> dict[str, Any]:
    """The cells.parquet row of `cell` from its trials: the swept values, trial counts, each
    mode's mean of MEAN_METRICS ('mean_<metric>_<mode>'), each hypothesis's '<key>_statistic',
    '_p', '_effect' (partial eta squared of the mode effect) and '_direction_ok', and
    'beats_<mode>' with its '_margin' (the other mode's mean RMSPE minus shared's, %) and '_p',
    and 'held_<direction>' for each of the paper's directions (True, False, or None where it
    cannot be judged; every name through `column_name`: H3' is H3p)."""
    done = frame[frame["complete"]]
    row: dict[str, Any] = {
        "cell": cell.id,
        **cell.values,
        "trials": len(frame),
        "complete": int(len(done)),
    }
    for metric in MEAN_METRICS:
        for mode in MODES:
            values = done.loc[done["mode"] == mode, metric].astype(float)
            row[column_name("mean", metric, mode)] = finite(values.mean()) if len(values) else None
    tests = hypothesis_tests(frame)
    for key, test in tests.items():
        effect = test.anova.first if test.anova else None
        row[column_name(key, "statistic")] = finite(effect.f) if effect else None
        row[column_name(key, "p")] = finite(effect.p) if effect else None
        row[column_name(key, "effect")] = finite(effect.partial_eta_squared) if effect else None
        row[column_name(key, "direction_ok")] = test.direction_ok
    for other in OTHERS:
        margin, p = _versus_shared(done, other)
        row[column_name("beats", other, "margin")] = margin
        row[column_name("beats", other, "p")] = p
        row[column_name("beats", other)] = bool(
            margin is not None and margin > 0 and p is not None and p < ALPHA
        )
    return {**row, **held_columns(frame, tests)}


def held_columns(frame: pd.DataFrame, tests: Tests | None = None) -> dict[str, bool | None]:
    """'held_<direction>' of each of the paper's directions on a cell's trials (a summary an
    earlier pbsc wrote has none: the sweep adds them from the cell's trials)."""
    return {column_name("held", k): v for k, v in directions_held(frame, tests).items()}


def _versus_shared(done: pd.DataFrame, other: str) -> tuple[float | None, float | None]:
    """(mean of `other` minus mean of shared, p of the mode effect) of BEATS_METRIC over the
    volunteers with every hand in both modes complete."""
    modes = (other, "shared")
    part = done[done["mode"].isin(modes)]
    cube = part.pivot_table(
        index="volunteer", columns=["mode", "hand"], values=BEATS_METRIC, aggfunc="mean"
    ).dropna()
    columns = [(m, h) for m in modes for h in HANDS]
    if len(cube) == 0 or not all(c in cube.columns for c in columns):
        return None, None
    y = cube[columns].to_numpy().reshape(len(cube), len(modes), len(HANDS))
    margin = finite(y[:, 0].mean() - y[:, 1].mean())
    if len(cube) < 2:
        return margin, None
    return margin, finite(rm_anova(y).first.p)


def write_sweep_report(
    cells: pd.DataFrame,
    axes: tuple[str, ...],
    out: pathlib.Path,
    source: str,
    design: str = "product",
) -> None:
    """report.md and report.html (and their figures) of the sweep whose cells.parquet rows are
    `cells` and whose swept columns are `axes`. The per-hypothesis figures need a product of
    the axes and at most MAX_PANELS panels; otherwise the robustness map stands for them."""
    varying = [a for a in axes if cells[a].nunique() > 1]
    shown = varying[:2]
    panels = int(np.prod([cells[a].nunique() for a in varying[2:]])) if varying[2:] else 1
    blocks: list[Block] = [
        Heading("Sweep report", 1),
        Paragraph(f"Source: {source}."),
        Paragraph(
            f"{len(cells)} cells, {int(cells['trials'].sum())} trials, "
            f"{int(cells['complete'].sum())} complete. Each cell is the full protocol on the "
            "same volunteers with the same trial seeds; statistics use complete trials only."
        ),
    ]
    if design != "product" or panels > MAX_PANELS:
        why = (
            "its cells vary one axis at a time, not a product of the axes"
            if design != "product"
            else f"they would need {panels} panels each (one per value of {', '.join(varying[2:])})"
        )
        figures: list[Block] = [
            Paragraph(f"No figure per hypothesis: {why}; the robustness map shows every cell.")
        ]
    else:
        if len(varying) > 2:
            blocks.append(
                Paragraph(
                    f"Figures are over {shown[0]} x {shown[1]}, one panel per value of "
                    f"{', '.join(varying[2:])}."
                )
            )
        figures = list(_figures(cells, shown, varying[2:], out))
    blocks += [
        *robustness_map(cells, varying, out),
        Heading("Where shared beats each other mode (RMSPE)"),
        Items(tuple(_region(cells, axes, other) for other in OTHERS)),
        Heading("Cells"),
        _cells_table(cells, axes),
        Heading("Figures"),
        *figures,
    ]
    (out / "report.md").write_text(Markdown().render(blocks))
    (out / "report.html").write_text(Html().render(blocks))


ROBUSTNESS_FIGURE = "robustness.png"


def _held(cells: pd.DataFrame, key: str) -> pd.Series:
    """Each cell's outcome of direction `key`: 1.0 held, 0.0 not, NaN not judged (or a
    cells.parquet written before the directions were)."""
    column = column_name("held", key)
    if column not in cells:
        return pd.Series(math.nan, index=cells.index)
    return cells[column].map(lambda v: math.nan if v is None or v is pd.NA else float(v))


def _values(row: pd.Series, axes: list[str]) -> str:
    """`row`'s values of `axes`: "a = 1, b = x"."""
    return ", ".join(f"{a} = {fmt(row[a], 3)}" for a in axes)


def _configuration(row: pd.Series, base: pd.Series, varying: list[str]) -> str:
    """A cell's configuration, named by its swept values but the seed that differ from the
    first cell's (`base`): "base" for the first cell's own."""
    return _values(row, [a for a in varying if a != SEED and row[a] != base[a]]) or "base"


def robustness_map(cells: pd.DataFrame, varying: list[str], out: pathlib.Path) -> list[Block]:
    """The robustness map: for each of the paper's directions, the share of cells in which it
    holds, in every cell and per configuration (its share of the seeds), as a table and one
    heatmap (directions x configurations)."""
    if not len(cells):
        return []
    base = cells.iloc[0]
    configurations = [_configuration(r, base, varying) for _, r in cells.iterrows()]
    names = list(dict.fromkeys(configurations))
    rows, grid = [], np.full((len(DIRECTIONS), len(names)), np.nan)
    for i, direction in enumerate(DIRECTIONS):
        held = _held(cells, direction.key)
        judged = held.dropna()
        by = held.groupby(configurations, sort=False).mean()
        for j, name in enumerate(names):
            grid[i, j] = by.get(name, math.nan)
        worst = by.dropna()
        weakest = (
            f"{worst.min():.0%} in {worst.idxmin()}" if len(worst) and worst.min() < 1 else "-"
        )
        share = (
            f"{int(judged.sum())} of {len(judged)} ({judged.mean():.0%})" if len(judged) else "-"
        )
        rows.append((direction.key, direction.claim, direction.paper, share, weakest))
    seeds = cells[SEED].nunique() if SEED in cells else 1
    blocks: list[Block] = [
        Heading("Robustness map: where each of the paper's directions holds"),
        Paragraph(
            f"A direction holds in a cell when shared mode comes out on the paper's side of "
            f"the means (or spreads), whatever the p-value (app/study/directions.py). "
            f"{len(cells)} cells: {len(names)} configuration(s) x {seeds} seed(s); a "
            "configuration is named by what differs from the first cell's ('base': "
            f"{_values(base, [a for a in varying if a != SEED])}). The last column is "
            "the configuration where it holds on the smallest share of seeds."
        ),
        Table(("direction", "claim", "the paper", "held in", "weakest"), tuple(rows)),
    ]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3.0 + 0.75 * len(names), 2.0 + 0.3 * len(DIRECTIONS)))
    image = ax.imshow(grid, cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto")
    for (i, j), value in np.ndenumerate(grid):
        label = f"{value:.0%}" if math.isfinite(value) else "-"
        ax.text(j, i, label, ha="center", va="center", fontsize=6)
    ax.set_yticks(range(len(DIRECTIONS)), [d.key for d in DIRECTIONS], fontsize=8)
    ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=7)
    ax.figure.colorbar(image, ax=ax, label="share of seeds where it holds")
    fig.tight_layout()
    fig.savefig(out / ROBUSTNESS_FIGURE, dpi=90, bbox_inches="tight")
    plt.close(fig)
    caption = (
        "The paper's directions (rows) in each configuration (columns): the share of its seeds "
        "on which shared mode comes out on the paper's side."
    )
    return [*blocks, Figure(1, ROBUSTNESS_FIGURE, caption)]


def _region(cells: pd.DataFrame, axes: tuple[str, ...], other: str) -> str:
    won = cells[cells[column_name("beats", other)].astype(bool)]
    where = "; ".join(
        ", ".join(f"{a} = {fmt(r[a])}" for a in axes) or "the one cell" for _, r in won.iterrows()
    )
    return (
        f"shared beats {other} (lower mean RMSPE, p < {ALPHA:g}) in {len(won)} of "
        f"{len(cells)} cells" + (f": {where}" if len(won) else "")
    )


def _cells_table(cells: pd.DataFrame, axes: tuple[str, ...]) -> Table:
    head = (
        *axes,
        "complete",
        *(f"RMSPE {m}" for m in MODES),
        *(f"{k} effect (p)" for k in PAPER_TABLE1),
    )
    rows = []
    for _, r in cells.iterrows():
        tests = (
            f"{fmt(r[column_name(k, 'effect')], 3)} ({fmt(r[column_name(k, 'p')], 2)})"
            for k in PAPER_TABLE1
        )
        rows.append(
            (
                *(fmt(r[a]) for a in axes),
                f"{r['complete']}/{r['trials']}",
                *(fmt(r[column_name("mean", "rmspe", m)], 3) for m in MODES),
                *tests,
            )
        )
    return Table(head, tuple(rows))


def _panels(cells: pd.DataFrame, rest: list[str]) -> list[tuple[str, pd.DataFrame]]:
    """(title, cells) per combination of the axes not drawn."""
    if not rest:
        return [("", cells)]
    values = [sorted(cells[a].unique()) for a in rest]
    out = []
    for combo in itertools.product(*values):
        chosen = np.logical_and.reduce([cells[a] == v for a, v in zip(rest, combo, strict=True)])
        title = ", ".join(f"{a} = {fmt(v)}" for a, v in zip(rest, combo, strict=True))
        out.append((title, cells[chosen]))
    return out


def _signed_effect(row: pd.Series, key: str) -> float:
    """Partial eta squared, negative where shared goes the other way than the paper expects."""
    effect, ok = row[column_name(key, "effect")], row[column_name(key, "direction_ok")]
    if effect is None or not math.isfinite(float(effect)):
        return math.nan
    return -float(effect) if ok is False else float(effect)


def _figures(
    cells: pd.DataFrame, shown: list[str], rest: list[str], out: pathlib.Path
) -> list[Figure]:
    """One figure per Table 1 hypothesis and one per "shared beats X"."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [*PAPER_TABLE1, *(column_name("beats", o) for o in OTHERS)]
    figures = []
    panels = _panels(cells, rest)
    for number, key in enumerate(keys, start=2):
        fig, axs = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.8), squeeze=False)
        for ax, (title, part) in zip(axs[0], panels, strict=True):
            _draw(ax, part, shown, key)
            ax.set_title(title or key, fontsize=9)
        fig.tight_layout()
        file = f"sweep_{column_name(key)}.png"
        fig.savefig(out / file, dpi=90)
        plt.close(fig)
        if key.startswith("beats_"):
            caption = (
                f"Shared against {key.removeprefix('beats_')}: mean RMSPE margin (% points, "
                f"positive: shared lower); * p < {ALPHA:g}, ** p < 0.01."
            )
        else:
            caption = (
                f"{key}: partial eta squared of the mode effect, negative where shared "
                f"goes against the paper's direction; * p < {ALPHA:g}, ** p < 0.01."
            )
        figures.append(Figure(number, file, caption))
    return figures


def _value_and_p(row: pd.Series, key: str) -> tuple[float, float]:
    if key.startswith("beats_"):
        margin, p = row[column_name(key, "margin")], row[column_name(key, "p")]
        return (math.nan if margin is None else float(margin)), (
            math.nan if p is None else float(p)
        )
    p = row[column_name(key, "p")]
    return _signed_effect(row, key), (math.nan if p is None else float(p))


def _stars(p: float) -> str:
    return "**" if p < 0.01 else "*" if p < ALPHA else ""


def _draw(ax: Any, cells: pd.DataFrame, shown: list[str], key: str) -> None:
    """A heatmap over two axes, a line over one, a bar for a single cell; p marked by stars."""
    pairs = [_value_and_p(r, key) for _, r in cells.iterrows()]
    values = np.array([v for v, _ in pairs])
    ps = [p for _, p in pairs]
    if len(shown) == 2:
        xs, ys = sorted(cells[shown[0]].unique()), sorted(cells[shown[1]].unique())
        grid = np.full((len(ys), len(xs)), np.nan)
        for (_, r), value, p in zip(cells.iterrows(), values, ps, strict=True):
            i, j = ys.index(r[shown[1]]), xs.index(r[shown[0]])
            grid[i, j] = value
            label = f"{value:.2g}{_stars(p)}" if math.isfinite(value) else "-"
            ax.text(j, i, label, ha="center", va="center", fontsize=8)
        bound = np.nanmax(np.abs(grid)) if np.isfinite(grid).any() else 1.0
        image = ax.imshow(grid, cmap="RdBu", vmin=-bound, vmax=bound, origin="lower", aspect="auto")
        ax.set_xticks(range(len(xs)), [fmt(x, 3) for x in xs])
        ax.set_yticks(range(len(ys)), [fmt(y, 3) for y in ys])
        ax.set_xlabel(shown[0])
        ax.set_ylabel(shown[1])
        ax.figure.colorbar(image, ax=ax)
    else:
        axis = cells[shown[0]] if shown else pd.Series(np.zeros(len(cells)))
        names = None if pd.api.types.is_numeric_dtype(axis) else sorted(axis.unique())
        # A named axis (`ic`) is drawn at its names' positions, in their sorted order.
        line = (axis if names is None else axis.map(names.index)).to_numpy(dtype=float)
        order = np.argsort(line)
        ax.plot(line[order], values[order], "o-")
        if names is not None:
            ax.set_xticks(range(len(names)), names)
        for x, value, p in zip(line, values, ps, strict=True):
            if _stars(p):
                ax.annotate(_stars(p), (x, value), ha="center", va="bottom")
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.set_xlabel(shown[0] if shown else "the one cell")
