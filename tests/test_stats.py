"""tgm.evaluate.stats' intervals and paired tests against statsmodels/scipy on fixed data, and the existing
summaries unchanged."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binomtest, bootstrap, norm
from statsmodels.stats.contingency_tables import mcnemar
from statsmodels.stats.proportion import proportion_confint

from tgm.evaluate import stats as st


@pytest.mark.parametrize("k,n", [(0, 8), (5, 8), (8, 8), (13, 40), (1, 1)])
def test_wilson_matches_statsmodels(k, n):
    lo, hi = proportion_confint(k, n, alpha=0.05, method="wilson")
    assert st.wilson_interval(k, n) == pytest.approx((100 * lo, 100 * hi))
    assert 0.0 <= st.wilson_interval(k, n)[0] <= 100 * k / n <= st.wilson_interval(k, n)[1] <= 100.0
    assert all(math.isnan(v) for v in st.wilson_interval(0, 0))


def test_success_interval_is_wilson_with_one_training_seed():
    outcomes = [1, 0, 1, 1, 0, 0, 1, 1, 1, 0]
    assert st.success_interval([outcomes]) == pytest.approx(st.wilson_interval(6, 10))
    assert all(math.isnan(v) for v in st.success_interval([]))


# the paired data every test below uses: 40 pairs, full (x) right on 30, the variant (y) on 22
X = np.array([1] * 30 + [0] * 10)
Y = np.array([1] * 20 + [0] * 10 + [1] * 2 + [0] * 8)     # n11=20, n10=10, n01=2, n00=8


def test_mcnemar_matches_statsmodels_and_binomial():
    r = st.mcnemar_exact(X, Y)
    assert (r["n"], r["n11"], r["n10"], r["n01"], r["n00"]) == (40, 20, 10, 2, 8)
    assert r["pvalue"] == pytest.approx(mcnemar([[20, 10], [2, 8]], exact=True).pvalue)
    assert r["pvalue"] == pytest.approx(binomtest(2, 12, 0.5).pvalue)
    assert st.mcnemar_exact([1, 0, 1], [1, 0, 1])["pvalue"] == 1.0
    with pytest.raises(ValueError):
        st.mcnemar_exact([1, 0], [1])


def test_bootstrap_agrees_with_scipy_and_is_deterministic():
    """One group: the ordinary bootstrap of the mean; scipy's percentile bootstrap gives the same interval up
    to Monte Carlo noise."""
    d = (Y - X).astype(float)
    ours = st.hierarchical_bootstrap([d], n_boot=20000)
    ref = bootstrap((d,), np.mean, confidence_level=0.95, n_resamples=20000, method="percentile",
                    random_state=np.random.default_rng(1)).confidence_interval
    assert ours == pytest.approx((ref.low, ref.high), abs=0.02)
    assert st.hierarchical_bootstrap([d]) == st.hierarchical_bootstrap([d])          # fixed seed
    assert st.hierarchical_bootstrap([d], seed=3) != st.hierarchical_bootstrap([d])


def test_hierarchical_bootstrap_matches_a_direct_resampling_loop():
    """The multinomial shortcut has the distribution of the two-level resampling written out."""
    groups = [np.array([1] * 7 + [0] * 3), np.array([1] * 2 + [0] * 8), np.array([1] * 5 + [0] * 5)]
    rng = np.random.default_rng(7)
    stat = []
    for _ in range(20000):
        picked = [groups[i] for i in rng.integers(0, len(groups), len(groups))]
        stat.append(np.concatenate([rng.choice(g, g.size, replace=True) for g in picked]).mean())
    ref = np.quantile(stat, [0.025, 0.975])
    ours = st.hierarchical_bootstrap(groups, n_boot=20000)
    assert ours == pytest.approx(tuple(ref), abs=0.035)
    # the seed variance widens the interval beyond Wilson on the pooled episodes
    pooled = st.wilson_interval(14, 30)
    lo, hi = st.success_interval(groups)
    assert lo < pooled[0] and hi > pooled[1]
    # never narrower than Wilson: three seeds with no success bootstrap to [0, 0]
    none = [np.zeros(20)] * 3
    assert st.hierarchical_bootstrap(none) == (0.0, 0.0)
    assert st.success_interval(none) == pytest.approx(st.wilson_interval(0, 60)) and st.wilson_interval(0, 60)[1] > 5


def test_pairs_to_settle_is_connors_formula():
    n10, n01, n = 10, 2, 40
    p10, p01 = n10 / n, n01 / n
    psi, delta = p10 + p01, p10 - p01
    direct = (norm.ppf(0.975) * math.sqrt(psi) + norm.ppf(0.8) * math.sqrt(psi - delta ** 2)) ** 2 / delta ** 2
    assert st.pairs_to_settle(n10, n01, n) == max(math.ceil(direct), n + 1)
    assert st.pairs_to_settle(1, 0, 8) == math.ceil((norm.ppf(0.975) * math.sqrt(1 / 8)
                                                     + norm.ppf(0.8) * math.sqrt(1 / 8 - 1 / 64)) ** 2 * 64)
    assert st.pairs_to_settle(3, 3, 20) is None and st.pairs_to_settle(0, 0, 8) is None
    assert st.pairs_to_settle(20, 0, 20) == 21          # never fewer than the pairs at hand


def test_average_interval_weighs_every_cell_equally():
    """25 unperturbed episodes at 60% and two perturbed cells of 4 at 0% and 25%: the average is 28.3%, which
    the pooled episodes (16 / 33 = 48.5%) would misstate; the interval is about the equal-weight average."""
    cells = [[[1] * 15 + [0] * 10], [[0] * 4], [[1] + [0] * 3]]
    lo, hi = st.average_interval(cells)
    mean = 100 * (15 / 25 + 0 + 1 / 4) / 3
    assert lo < mean < hi < 100 * 16 / 33
    rng = np.random.default_rng(1)      # a direct bootstrap of the equal-weight average, cell by cell
    direct = np.mean([rng.choice(np.asarray(c[0], float), size=(4000, len(c[0]))).mean(1) for c in cells], axis=0)
    dlo, dhi = 100 * np.quantile(direct, [0.025, 0.975])
    assert abs(lo - dlo) < 3.0 and abs(hi - dhi) < 3.0
    # several training seeds; a cell without episodes in one seed has no interval
    assert math.isnan(st.average_interval([[[1, 0], [1]], [[0], []]])[0])
    lo2, hi2 = st.average_interval([[[1, 0, 1], [0, 0, 1]], [[1], [0]]])
    assert 0 <= lo2 < hi2 <= 100


def test_claim_verdict_is_decided_by_the_interval():
    assert st.claim_verdict((1.0, 20.0)) == st.REPRODUCED
    assert st.claim_verdict((-20.0, -1.0)) == st.CONTRADICTED
    assert st.claim_verdict((-1.0, 20.0)) == st.INCONCLUSIVE
    assert st.claim_verdict((0.0, 20.0)) == st.INCONCLUSIVE
    assert st.claim_verdict((math.nan, math.nan)) == st.INCONCLUSIVE
    # an interval that excludes 0 on a handful of pairs while the exact test does not: inconclusive
    assert st.claim_verdict((12.5, 62.5), pvalue=0.25) == st.INCONCLUSIVE
    assert st.claim_verdict((12.5, 62.5), pvalue=0.01) == st.REPRODUCED


def test_paired_comparison():
    r = st.paired_comparison([(X, Y)])
    assert (r["n"], r["n10"], r["n01"], r["groups"]) == (40, 10, 2, 1)
    assert (r["x_rate"], r["y_rate"], r["diff"]) == pytest.approx((75.0, 55.0, -20.0))
    lo, hi = st.hierarchical_bootstrap([(Y - X).astype(float)])
    assert r["ci"] == pytest.approx((100 * lo, 100 * hi))
    assert r["pvalue"] == pytest.approx(mcnemar([[20, 10], [2, 8]], exact=True).pvalue)
    assert r["ci"][1] < 0 and r["verdict"] == st.REPRODUCED and r["n_needed"] is None
    # the small, one-sided case: 3 of 8 discordant, all for x
    small = st.paired_comparison([([1, 1, 1, 0, 0, 1, 0, 0], [0, 0, 0, 0, 0, 1, 0, 0])])
    assert small["pvalue"] == pytest.approx(0.25) and small["verdict"] == st.INCONCLUSIVE
    assert small["n_needed"] == st.pairs_to_settle(3, 0, 8)
    # a variant better than the reference everywhere: contradicted
    assert st.paired_comparison([(Y, X)])["verdict"] == st.CONTRADICTED
    # several training seeds: pooled pairs, one seed-level bootstrap
    two = st.paired_comparison([(X, Y), (X[:20], Y[:20])])
    assert two["n"] == 60 and two["groups"] == 2
    assert st.paired_comparison([])["n"] == 0


def test_existing_summaries_unchanged():
    recs = [{"task": "a", "setting": "none", "repeat": r, "success": e < 2 + r} for r in range(2) for e in range(4)]
    ms = st.mean_std(recs)
    assert ms.loc[0, "mean"] == pytest.approx(62.5) and ms.loc[0, "std"] == pytest.approx(17.677669529)
    assert st.summarize(recs)["episodes"] == 8
