"""The study's statistics: the repeated-measures ANOVA, its effect sizes and its
Greenhouse-Geisser correction by hand, against statsmodels, and the paper's tests on a frame."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.anova import AnovaRM

from app.study.statistics import (
    COMPARISONS,
    PAPER_TABLE1,
    contrasts,
    greenhouse_geisser,
    hypothesis_tests,
    rm_anova,
)

HAND_EXAMPLE = np.array([[1, 2, 6], [2, 3, 4], [3, 5, 5], [2, 6, 9]], dtype=float)
"""4 subjects x 3 levels: level means 2, 4, 6, subject means 3, 3, 13/3, 17/3, grand mean 4."""


def test_a_one_way_anova_by_hand():
    # SS_A = 4 ((2-4)^2 + 0 + (6-4)^2) = 32; SS_S = 3 (1 + 1 + 1/9 + 25/9) = 44/3;
    # SS_total = 17 + 5 + 3 + 33 = 58; SS_error = 58 - 32 - 44/3 = 34/3.
    effect = rm_anova(HAND_EXAMPLE).first
    assert (effect.df_effect, effect.df_error) == (2.0, 6.0)
    assert effect.f == pytest.approx((32 / 2) / ((34 / 3) / 6))  # 144/17
    assert effect.p == pytest.approx(stats.f.sf(144 / 17, 2, 6))
    assert effect.partial_eta_squared == pytest.approx(32 / (32 + 34 / 3))  # 48/65
    assert effect.generalised_eta_squared == pytest.approx(32 / (32 + 44 / 3 + 34 / 3))  # 16/29


def test_the_greenhouse_geisser_epsilon_by_hand():
    # Deviations from the level means: (-1, 0, 1, 0), (-2, -1, 1, 2), (0, -2, -1, 3), so the
    # covariance (n - 1 = 3) is S = [[2, 3, -1], [3, 10, 7], [-1, 7, 14]] / 3. Row means of S
    # 4/9, 20/9, 20/9, grand mean 44/27; double-centred D = S - rows - columns + grand =
    # [[38, -1, -37], [-1, 14, -13], [-37, -13, 50]] / 27.
    # epsilon = tr(D)^2 / ((k - 1) sum(D^2)) = (102/27)^2 / (2 * 7218/729) = 289/401.
    effect = rm_anova(HAND_EXAMPLE).first
    assert effect.epsilon == pytest.approx(289 / 401)
    assert effect.p_corrected == pytest.approx(stats.f.sf(144 / 17, 2 * 289 / 401, 6 * 289 / 401))
    assert effect.p_corrected > effect.p
    assert greenhouse_geisser(HAND_EXAMPLE @ contrasts(3)) == pytest.approx(289 / 401)


def test_epsilon_is_one_for_two_levels_and_at_its_bounds_otherwise():
    rng = np.random.default_rng(3)
    two = rm_anova(rng.normal(size=(6, 2, 2)))
    for effect in (two.first, two.second, two.interaction):
        assert effect is not None
        assert effect.epsilon == pytest.approx(1.0) and effect.p_corrected == pytest.approx(
            effect.p
        )
    # Spherical: every level difference has the same variance, so epsilon = 1.
    spherical = np.array([[0, 0, 0], [1, -1, 0], [0, 1, -1], [-1, 0, 1]], dtype=float)
    assert rm_anova(spherical + [1, 2, 3]).first.epsilon == pytest.approx(1.0)
    # One pattern of differences only (rank 1): epsilon at its lower bound 1 / (k - 1).
    rank_one = np.outer([1, 2, 3, 4], [1, 0, -1]) + [1, 2, 3]
    assert rm_anova(rank_one).first.epsilon == pytest.approx(0.5)


def test_contrasts_are_orthonormal_and_orthogonal_to_the_constant():
    for k in (2, 3, 5):
        c = contrasts(k)
        assert c.shape == (k, k - 1)
        assert np.allclose(c.T @ c, np.eye(k - 1)) and np.allclose(c.sum(axis=0), 0.0)


def test_a_two_way_anova_matches_statsmodels_and_the_classical_sums_of_squares():
    rng = np.random.default_rng(1)
    y = rng.normal(size=(7, 3, 2)) + np.array([0, 0.5, 1])[None, :, None]
    y += rng.normal(size=(7, 1, 1))
    long = pd.DataFrame([{"s": i, "a": a, "b": b, "v": y[i, a, b]}
                         for i in range(7) for a in range(3) for b in range(2)])  # fmt: skip
    table = AnovaRM(long, "v", "s", within=["a", "b"]).fit().anova_table
    result = rm_anova(y)
    for effect, row in ((result.first, "a"), (result.second, "b"), (result.interaction, "a:b")):
        assert effect is not None
        assert effect.f == pytest.approx(table.loc[row, "F Value"])
        assert effect.p == pytest.approx(table.loc[row, "Pr > F"])
    m, ma, mb = y.mean(), y.mean(axis=(0, 2)), y.mean(axis=(0, 1))
    mi, mia, mib = y.mean(axis=(1, 2)), y.mean(axis=2), y.mean(axis=1)
    ss_a = 7 * 2 * np.sum((ma - m) ** 2)
    ss_s = 3 * 2 * np.sum((mi - m) ** 2)
    ss_as = 2 * np.sum((mia - mi[:, None] - ma[None, :] + m) ** 2)
    ss_bs = 3 * np.sum((mib - mi[:, None] - mb[None, :] + m) ** 2)
    ss_total = np.sum((y - m) ** 2)
    ss_b = 7 * 3 * np.sum((mb - m) ** 2)
    ss_ab = 7 * np.sum((y.mean(axis=0) - ma[:, None] - mb[None, :] + m) ** 2)
    ss_abs = ss_total - ss_a - ss_b - ss_ab - ss_s - ss_as - ss_bs
    assert result.first.partial_eta_squared == pytest.approx(ss_a / (ss_a + ss_as))
    assert result.first.generalised_eta_squared == pytest.approx(
        ss_a / (ss_a + ss_s + ss_as + ss_bs + ss_abs)
    )


def test_bad_shapes_are_refused_naming_the_shape():
    with pytest.raises(ValueError, match=r"shape \(1, 3\)"):
        rm_anova(np.ones((1, 3)))
    with pytest.raises(ValueError, match="1 dimensions"):
        rm_anova(np.ones(3))


def study_frame(volunteers: int = 6, seed: int = 0) -> pd.DataFrame:
    """A hand-made study: every volunteer x hand x mode, with person, hand and mode effects."""
    rng = np.random.default_rng(seed)
    rows = []
    for v in range(volunteers):
        person = rng.normal(0.0, 0.02)
        for hand, worse in (("dominant", 0.0), ("non-dominant", 0.03)):
            for mode, gain in (("standalone", 0.0), ("shared", 0.02), ("impedance", 0.01)):
                rows.append({"volunteer": f"V{v}", "hand": hand, "mode": mode, "complete": True,
                             "eta_exec": 0.9 + person - worse + gain + rng.normal(0, 0.005),
                             "rmspe": 10 - 100 * gain + rng.normal(0, 1 + 20 * gain),
                             "force": 5 + 2 * (mode == "impedance") + rng.normal(0, 0.5),
                             "command_variation": 50 + rng.normal(0, 3),
                             "intervention_level": 100 - abs(rng.normal(2 + gain, 1)),
                             })  # fmt: skip
    return pd.DataFrame(rows)


def test_the_papers_tests_use_their_repeated_measures_anova_with_their_numbers():
    frame = study_frame()
    result = hypothesis_tests(frame)
    two = frame[frame["mode"] != "impedance"]
    expected = AnovaRM(two, "eta_exec", "volunteer", within=["mode", "hand"]).fit()
    h1 = result["H1"].anova
    assert h1 is not None
    assert h1.first.p == pytest.approx(expected.anova_table.loc["mode", "Pr > F"])
    assert result["H1"].direction_ok is True
    # H4: the same ANOVA on Brown-Forsythe's |RMSPE - median of its mode|.
    spread = two.assign(rmspe=(two["rmspe"] - two.groupby("mode")["rmspe"].transform("median")))
    spread["rmspe"] = spread["rmspe"].abs()
    h4 = AnovaRM(spread, "rmspe", "volunteer", within=["mode", "hand"]).fit().anova_table
    assert result["H4"].anova is not None
    assert result["H4"].anova.first.p == pytest.approx(h4.loc["mode", "Pr > F"])
    assert result["H4"].value("shared") == pytest.approx(
        two[two["mode"] == "shared"]["rmspe"].var()
    )
    wide = two.pivot_table(index=["volunteer", "mode"], columns="hand", values="eta_exec")
    delta = (wide["dominant"] - wide["non-dominant"]).unstack()
    paired = stats.ttest_rel(delta["standalone"], delta["shared"])
    h3 = result["H3"].anova
    assert h3 is not None and h3.first.p == pytest.approx(paired.pvalue)
    assert h3.first.f == pytest.approx(paired.statistic**2)
    assert result["H3'"].volunteers is not None and 1 <= len(result["H3'"].volunteers) <= 3
    three = AnovaRM(frame, "force", "volunteer", within=["mode", "hand"]).fit().anova_table
    omnibus = result["SA-SC-IC force"].anova
    assert omnibus is not None
    assert omnibus.first.p == pytest.approx(three.loc["mode", "Pr > F"])
    assert 0.5 <= omnibus.first.epsilon <= 1.0
    sc_ic = result["SC-IC force"]
    assert sc_ic.modes == ("shared", "impedance") and sc_ic.direction_ok is True


def test_every_test_is_in_the_summary_with_statistic_p_effect_size_and_gg():
    result = hypothesis_tests(study_frame())
    assert list(result)[: len(PAPER_TABLE1)] == list(PAPER_TABLE1)
    one_mode = {f"IL {code} vs 100 %" for code in ("SA", "SC", "IC")}
    absolute = {"H3 |delta|", "H3' |delta|"}
    assert set(result) == {*PAPER_TABLE1, *(c.key for c in COMPARISONS), *one_mode, *absolute}
    for key in ("H1", "H1 eta_s", "H1 eta_h", "SA-SC eta_exec",
                "spread SA-SC command_variation", "spread SA-SC intervention_level",
                "SC-IC eta_exec", "SA-SC-IC eta_exec",
                "spread SA-SC-IC eta_exec", "spread SC-IC completion_time"):  # fmt: skip
        assert key in result
    summary = result["SA-SC-IC force"].as_dict()
    for name in ("statistic", "p_value", "partial_eta_squared", "generalised_eta_squared",
                 "gg_epsilon", "gg_p_value", "paper_p_value", "test", "why"):  # fmt: skip
        assert name in summary
    assert summary["gg_p_value"] >= summary["p_value"]
    # No column for completion time in this frame: the test says why instead of a number.
    missing = result["SC-IC completion_time"].as_dict()
    assert missing["p_value"] is None and "fewer than 2" in missing["note"]


def test_il_is_tested_against_100_percent_by_the_one_sample_t_test():
    from scipy import stats

    frame = study_frame(volunteers=8)
    result = hypothesis_tests(frame)
    for mode, code in (("standalone", "SA"), ("shared", "SC"), ("impedance", "IC")):
        per = frame[frame["mode"] == mode].groupby("volunteer")["intervention_level"].mean()
        t = stats.ttest_1samp(per, 100.0)
        test = result[f"IL {code} vs 100 %"]
        assert test.anova is not None and test.n_subjects == 8
        assert test.anova.first.f == pytest.approx(t.statistic**2)
        assert test.anova.first.p == pytest.approx(t.pvalue)
        assert test.value(mode) == pytest.approx(per.mean())


def test_h3_on_the_size_of_the_gap_between_the_hands():
    frame = study_frame(volunteers=6)
    result = hypothesis_tests(frame)
    done = frame[frame["mode"] != "impedance"]
    wide = done.pivot_table(index=["volunteer", "mode"], columns="hand", values="eta_exec")
    size = (wide["dominant"] - wide["non-dominant"]).abs().reset_index(name="gap")
    expected = AnovaRM(size, "gap", "volunteer", within=["mode"]).fit().anova_table
    test = result["H3 |delta|"]
    assert test.anova is not None
    assert test.anova.first.p == pytest.approx(expected.loc["mode", "Pr > F"])
    assert test.value("shared") == pytest.approx(size[size["mode"] == "shared"]["gap"].mean())
    assert result["H3' |delta|"].paper_p == "0.0421" and result["H3 |delta|"].paper_p == "0.848"


def test_h3_prime_is_honest_about_its_selection_and_warns_on_few_volunteers():
    result = hypothesis_tests(study_frame(volunteers=6))
    h3 = result["H3'"]
    assert "regression to the mean" in h3.why and "biased toward confirming" in h3.why
    assert h3.n_subjects == 2 and h3.warning is not None and "fewer than 3" in h3.warning
    many = hypothesis_tests(study_frame(volunteers=9))["H3'"]
    assert many.n_subjects == 3 and many.warning is None
