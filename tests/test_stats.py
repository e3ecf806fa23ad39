"""tgm.evaluate.stats' intervals and paired tests against statsmodels/scipy on fixed data, and the existing
summaries unchanged."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest, nct, norm, ttest_1samp
from scipy.stats import t as student_t
from statsmodels.stats.contingency_tables import mcnemar
from statsmodels.stats.multitest import multipletests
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


def _seeds(rates, n=20, seed=0):
    """One 0/1 group of ``n`` episodes per training seed, at the given success rates."""
    rng = np.random.default_rng(seed)
    return [(rng.random(n) < p).astype(int) for p in rates]


def test_success_interval_with_several_seeds_is_wilson_at_the_effective_size():
    """Seeds that agree: the pooled Wilson (design effect 1); seeds that disagree: Wilson at n / deff with
    Korn-Graubard's (z / t_{S-1})^2, written out here."""
    same = [np.array([1] * 7 + [0] * 3)] * 3
    assert st.success_interval(same) == pytest.approx(st.wilson_interval(21, 30))
    groups = [np.array([1] * 7 + [0] * 3), np.array([1] * 2 + [0] * 8), np.array([1] * 5 + [0] * 5)]
    p, n, s = 14 / 30, 30, 3
    between = s / (s - 1) * sum(10 ** 2 * (g.mean() - p) ** 2 for g in groups) / n ** 2
    deff = between / (p * (1 - p) / n)
    n_eff = n / deff * (norm.ppf(0.975) / student_t.ppf(0.975, s - 1)) ** 2
    lo, hi = proportion_confint(p * n_eff, n_eff, method="wilson")
    assert deff > 1 and st.success_interval(groups) == pytest.approx((100 * lo, 100 * hi))
    pooled = st.wilson_interval(14, 30)
    assert st.success_interval(groups)[0] < pooled[0] and st.success_interval(groups)[1] > pooled[1]
    # no success in any seed: the pooled Wilson, never [0, 0]
    none = [np.zeros(20)] * 3
    assert st.success_interval(none) == pytest.approx(st.wilson_interval(0, 60)) and st.wilson_interval(0, 60)[1] > 5


def test_average_interval_weighs_every_cell_equally():
    """25 unperturbed episodes at 60% and two perturbed cells of 4 at 0% and 25%: the average is 28.3%, which
    the pooled episodes (16 / 33 = 48.5%) would misstate; with one seed the interval is Wilson at the average's
    binomial size K^2 / sum(1 / N_k)."""
    cells = [[[1] * 15 + [0] * 10], [[0] * 4], [[1] + [0] * 3]]
    lo, hi = st.average_interval(cells)
    mean = (15 / 25 + 0 + 1 / 4) / 3
    n = 9 / (1 / 25 + 1 / 4 + 1 / 4)
    w = proportion_confint(mean * n, n, method="wilson")
    assert (lo, hi) == pytest.approx((100 * w[0], 100 * w[1])) and lo < 100 * mean < hi
    # several training seeds; a cell without episodes in one seed has no interval
    assert math.isnan(st.average_interval([[[1, 0], [1]], [[0], []]])[0])
    lo2, hi2 = st.average_interval([[[1, 0, 1], [0, 0, 1]], [[1], [0]]])
    assert 0 <= lo2 < hi2 <= 100
    # equal counts: the same as the pooled cell's interval
    a, b = _seeds([0.3, 0.6, 0.5], seed=1), _seeds([0.7, 0.2, 0.4], seed=2)
    pooled = [np.concatenate([x, y]) for x, y in zip(a, b)]
    assert st.average_interval([a, b]) == pytest.approx(st.success_interval(pooled))


def test_claim_verdict_is_decided_by_the_interval():
    assert st.claim_verdict((1.0, 20.0)) == st.REPRODUCED
    assert st.claim_verdict((-20.0, -1.0)) == st.CONTRADICTED
    assert st.claim_verdict((-1.0, 20.0)) == st.INCONCLUSIVE
    assert st.claim_verdict((0.0, 20.0)) == st.INCONCLUSIVE
    assert st.claim_verdict((math.nan, math.nan)) == st.INCONCLUSIVE
    # an interval that excludes 0 while the (adjusted) test does not: inconclusive
    assert st.claim_verdict((12.5, 62.5), pvalue=0.25) == st.INCONCLUSIVE
    assert st.claim_verdict((12.5, 62.5), pvalue=0.01) == st.REPRODUCED


def test_paired_comparison_with_one_seed_is_mcnemar_and_a_t_interval_over_pairs():
    r = st.paired_comparison([(X, Y)])
    assert (r["n"], r["n10"], r["n01"], r["groups"], r["cluster"]) == (40, 10, 2, 1, "episode")
    assert (r["x_rate"], r["y_rate"], r["diff"]) == pytest.approx((75.0, 55.0, -20.0))
    ci = ttest_1samp(Y - X, 0).confidence_interval(0.95)
    assert r["ci"] == pytest.approx((100 * ci.low, 100 * ci.high))
    assert r["pvalue"] == pytest.approx(mcnemar([[20, 10], [2, 8]], exact=True).pvalue)
    assert r["ci"][1] < 0 and r["verdict"] == st.REPRODUCED
    # the small, one-sided case: 3 of 8 discordant, all for x: the interval may exclude 0, the exact test not
    small = st.paired_comparison([([1, 1, 1, 0, 0, 1, 0, 0], [0, 0, 0, 0, 0, 1, 0, 0])])
    assert small["pvalue"] == pytest.approx(0.25) and small["verdict"] == st.INCONCLUSIVE
    assert st.paired_comparison([(Y, X)])["verdict"] == st.CONTRADICTED
    assert st.paired_comparison([])["n"] == 0


def _gee(d_groups, cov_type):
    import statsmodels.api as sm
    from statsmodels.genmod.cov_struct import Exchangeable
    from statsmodels.genmod.generalized_estimating_equations import GEE

    d = np.concatenate(d_groups).astype(float)
    g = np.concatenate([[i] * len(x) for i, x in enumerate(d_groups)])
    fit = GEE(d, np.ones((d.size, 1)), groups=g, cov_struct=Exchangeable(),
              family=sm.families.Gaussian()).fit(cov_type=cov_type)
    return float(fit.params[0]), float(fit.bse[0])


def test_paired_comparison_with_seeds_is_statsmodels_gee_clustered_by_seed():
    """Seeds of equal size: the estimate is statsmodels' GEE (exchangeable, clustered by training seed); its
    variance is the GEE's plain sandwich times S/(S-1) and the bias-reduced (Mancl-DeRouen) sandwich times
    (S-1)/S -- the Kauermann-Carroll one, i.e. the paired t test on the seed means (scipy)."""
    xs, ys = _seeds([0.7, 0.4, 0.55, 0.6], n=30, seed=3), _seeds([0.5, 0.45, 0.3, 0.5], n=30, seed=4)
    r = st.paired_comparison(list(zip(xs, ys)))
    d = [y - x for x, y in zip(xs, ys)]
    s = len(d)
    est, robust = _gee(d, "robust")
    _, md = _gee(d, "bias_reduced")
    assert r["diff"] == pytest.approx(100 * est) and r["cluster"] == "training seed" and r["df"] == s - 1
    assert (r["se"] / 100) ** 2 == pytest.approx(robust ** 2 * s / (s - 1))
    assert (r["se"] / 100) ** 2 == pytest.approx(md ** 2 * (s - 1) / s)
    t = ttest_1samp([g.mean() for g in d], 0)
    assert r["pvalue"] == pytest.approx(t.pvalue)
    ci = t.confidence_interval(0.95)
    assert r["ci"] == pytest.approx((100 * ci.low, 100 * ci.high))
    assert r["mcnemar_p"] == pytest.approx(st.mcnemar_exact(np.concatenate(xs), np.concatenate(ys))["pvalue"])
    # the variance components the design calculator uses
    within = sum(((g - g.mean()) ** 2).sum() for g in d) / (s * 30 - s)
    assert r["within_var"] == pytest.approx(within)
    assert r["between_var"] == pytest.approx(max(0.0, np.var([g.mean() for g in d], ddof=1) - within / 30))


def test_seed_level_se_is_floored_at_the_episodes():
    """Three seeds with the same mean difference: no seed variance is seen, yet their episodes vary; the
    standard error is the episodes' (no p = 0 from three equal numbers)."""
    x = np.array([1, 1, 0, 0, 1, 0, 1, 0, 1, 1])
    y = np.array([0, 1, 0, 1, 0, 0, 1, 0, 0, 1])          # mean difference -0.2 in every seed
    r = st.paired_comparison([(x, y)] * 3)
    d = np.tile(y - x, 3)
    within = 3 * ((y - x - (y - x).mean()) ** 2).sum() / (30 - 3)
    assert r["se"] == pytest.approx(100 * math.sqrt(within / 30)) and r["pvalue"] > 0.05
    assert d.mean() == pytest.approx(r["diff"] / 100)


def test_family_wise_adjustment_is_statsmodels_holm_and_bh():
    p = [0.0078, 0.03, None, 0.2, 0.012, math.nan]
    finite = [0.0078, 0.03, 0.2, 0.012]
    for method in ("holm", "fdr_bh"):
        ref = multipletests(finite, alpha=0.05, method=method)[1]
        got = st.adjust(p, method)
        assert [got[i] for i in (0, 1, 3, 4)] == pytest.approx(list(ref))
        assert math.isnan(got[2]) and math.isnan(got[5])
    assert st.adjust([0.01] * 14, "holm")[0] == pytest.approx(0.14)
    # the quick preset's old "contradicted" (p = 0.012 on 24 pairs, one of 14 rows) does not survive the family
    holm = st.adjust([0.012] + [0.3] * 13, "holm")[0]
    assert holm == pytest.approx(0.168) and st.claim_verdict((-30.0, -2.0), holm) == st.INCONCLUSIVE


def test_one_sided_bound_is_the_t_quantile():
    r = st.paired_comparison([(x, y) for x, y in zip(_seeds([0.6, 0.5, 0.7]), _seeds([0.5, 0.5, 0.4], seed=9))])
    assert st.one_sided_bound(r, upper=True) == pytest.approx(r["diff"] + student_t.ppf(0.95, 2) * r["se"])
    assert st.one_sided_bound(r, upper=False) < r["ci"][1] and st.one_sided_bound(r, upper=False) > r["ci"][0]


def test_design_calculator():
    """Power is the noncentral t's; the pairs it names reach 80% and one fewer does not; where the seed variance
    alone keeps the power below 80%, no number of episodes can at this many seeds, but more seeds can."""
    w, b, delta = 0.4, 0.002, 0.05
    q = student_t.ppf(0.975, 4)
    ncp = delta / math.sqrt((b + w / 50) / 5)
    assert st.detection_power(delta, 5, 50, w, b) == pytest.approx(nct.sf(q, 4, ncp) + nct.cdf(-q, 4, ncp))
    r = {"groups": 3, "pairs_per_seed": 100, "within_var": w, "between_var": 0.0}
    d = st.detection_design(5.0, r)
    assert st.detection_power(delta, 3, d["pairs"], w, 0.0) >= 0.8 > st.detection_power(delta, 3, d["pairs"] - 1, w, 0.0)
    assert st.detection_power(delta, d["seeds"], 100, w, 0.0) >= 0.8 > st.detection_power(delta, d["seeds"] - 1, 100, w, 0.0)
    big = st.detection_design(5.0, {**r, "between_var": 0.01})
    assert big["pairs"] is None and big["seeds"] is not None and big["seeds"] > 3
    assert st.detection_design(5.0, {**r, "groups": 1}) == {}
    # a stricter family level needs more
    assert st.detection_design(5.0, r, alpha=0.05 / 14)["pairs"] > d["pairs"]


def _calibration():
    spec = importlib.util.spec_from_file_location("inference_calibration",
                                                  Path(__file__).parents[1] / "benchmarks/inference_calibration.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_calibration_small_case(tmp_path, capsys):
    """The simulation's two-cell case (3 seeds, 20 episodes, 50%, seed SD 0 and 0.6): the seed-level t test
    holds its level and coverage; the plain sandwich with a normal quantile does not (3 clusters)."""
    out = tmp_path / "ic.json"
    assert _calibration().main(["--quick", "--replicates", "300", "--boot", "200", "--out", str(out)]) == 0
    line = json.loads(capsys.readouterr().out)
    assert line == json.loads(out.read_text()) and len(line["cells"]) == 2
    m = line["methods"]
    assert m["seed_t"]["type_I_max"] <= 0.06 and 0.91 <= m["seed_t"]["coverage_min"] <= m["seed_t"]["coverage_max"] <= 0.99
    assert m["gee_sandwich_z"]["type_I_max"] > 0.15
    assert m["cell_wilson_deff_t"]["coverage_min"] >= 0.91


def test_existing_summaries_unchanged():
    recs = [{"task": "a", "setting": "none", "repeat": r, "success": e < 2 + r} for r in range(2) for e in range(4)]
    ms = st.mean_std(recs)
    assert ms.loc[0, "mean"] == pytest.approx(62.5) and ms.loc[0, "std"] == pytest.approx(17.677669529)
    assert st.summarize(recs)["episodes"] == 8


@pytest.mark.slow
def test_calibration_full_grid_reproduces_the_committed_result(tmp_path, capsys):
    """The whole grid (about 35 CPU-minutes on this machine's cores under load): the committed
    docs/results/inference_calibration.json, both stages, comes out of the script again (fixed seeds), and what
    RESULTS.md's method note says of it holds: the pooled McNemar + bootstrap rule breaks its level with seed
    variance, the seed-level t test does not on average in any (seeds, SD) group."""
    committed = json.loads((Path(__file__).parents[1] / "docs/results/inference_calibration.json").read_text())
    out = tmp_path / "ic.json"
    mod = _calibration()
    assert mod.main(["--replicates", str(committed["replicates"]), "--seed", str(committed["seed"]),
                     "--out", str(out)]) == 0
    assert mod.main(["--confirm", str(out), "--confirm-replicates",
                     str(committed["confirmation"]["replicates"])]) == 0
    capsys.readouterr()
    got = json.loads(out.read_text())
    assert got["cells"] == committed["cells"]
    assert got["confirmation"]["rows"] == committed["confirmation"]["rows"]
    assert got["methods"]["pooled_mcnemar_bootstrap"]["type_I_max"] > 0.15
    for g in {(c["seeds"], c["sd"]) for c in got["cells"]}:
        mine = [c["seed_t"] for c in got["cells"] if (c["seeds"], c["sd"]) == g]
        assert np.mean([c["type_I"] for c in mine]) <= 0.06
        assert 0.94 <= np.mean([c["coverage"] for c in mine]) <= 0.97


def test_wrong_object_benchmark_finds_the_first_wrong_grasp():
    spec = importlib.util.spec_from_file_location("wrong_object", Path(__file__).parents[1] / "benchmarks/wrong_object.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def rec(held, wrong, n=6):
        return {"task": "stack_cups", "failure_cause": "wrong_object" if wrong else None, "n_actions": n,
                "expert_plan_length": 4, "events": {"wrong_object": wrong},
                "actions": [{"index": i, "held": [h] if h else []} for i, h in enumerate(held)]}

    records = [rec(["cup_0", None, "cup_base", None], ["cup_base"]),      # right first grasp, wrong at action 2
               rec(["cup_base", None], ["cup_base"], n=25),              # wrong from the start
               rec(["cup_0", None, "cup_1", None], []),                  # a success
               {**rec([], []), "task": "open_drawer"}]
    got = mod.wrong_grasps(records, "stack_cups")
    assert got["episodes"] == 3 and got["wrong_object"] == 2 and got["first_grasp_was_right"] == 1
    assert got["first_wrong_grasp_at"] == {"0": 1, "2": 1} and got["wrong_object_held"] == {"cup_base": 2}
    assert got["actions_median"] == 15.5 and got["expert_plan_length_median"] == 4


def test_wrong_object_benchmark_reads_evaluation_folders_records(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("wrong_object", Path(__file__).parents[1] / "benchmarks/wrong_object.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    wrong = {"task": "stack_cups", "failure_cause": "wrong_object", "n_actions": 25, "expert_plan_length": 4,
             "variation": 0, "events": {"wrong_object": ["cup_base"]},
             "actions": [{"index": 0, "held": ["cup_base"], "gripper_open": False}]}
    files = [tmp_path / "a.jsonl", tmp_path / "b.jsonl"]
    files[0].write_text(json.dumps(wrong) + "\n")
    files[1].write_text(json.dumps({**wrong, "failure_cause": None, "events": {"wrong_object": []}}) + "\n\n")
    assert mod.main(["--records", f"arm={files[0]},{files[1]}"]) == 0
    got = json.loads(capsys.readouterr().out)["variants"]["arm"]
    assert got["episodes"] == 2 and got["wrong_object"] == 1 and got["first_wrong_grasp_at"] == {"0": 1}
    with pytest.raises(SystemExit):
        mod.main(["--records", "no-name"])


def test_wrong_object_benchmark_measures_the_first_release_against_the_experts():
    spec = importlib.util.spec_from_file_location("wrong_object", Path(__file__).parents[1] / "benchmarks/wrong_object.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def rec(variation, release_err, cause=None, expert_opens=True):
        grasp = {"held": ["cup_0"], "gripper_open": False, "expert": {"gripper_open": False, "position_error_m": 0.01}}
        release = {"held": [], "gripper_open": True,
                   "expert": {"gripper_open": expert_opens, "position_error_m": release_err}}
        return {"task": "stack_cups", "variation": variation, "failure_cause": cause,
                "actions": [{"held": [], "gripper_open": True}, grasp, release]}

    records = [rec(3, 0.02), rec(25, 0.30, "wrong_object"), rec(45, 0.20, "wrong_object"),
               rec(5, 0.5, expert_opens=False),                          # the expert does not let go there: skipped
               {"task": "stack_cups", "variation": 0, "actions": [{"held": [], "gripper_open": True}]}]
    got = mod.first_release(records, "stack_cups", far_m=0.13, groups=20)
    assert got["releases"] == 3 and got["far"] == 2 and got["median_m"] == 0.2
    assert got["by_outcome"] == {"success": {"releases": 1, "far": 0}, "wrong_object": {"releases": 2, "far": 2}}
    assert got["by_variation_group"] == {"0": {"releases": 1, "far": 0}, "1": {"releases": 1, "far": 1},
                                         "2": {"releases": 1, "far": 1}}


def test_junit_compare_sums_the_tests_both_runs_have(tmp_path):
    spec = importlib.util.spec_from_file_location("junit_compare", Path(__file__).parents[1] / "benchmarks/junit_compare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    (tmp_path / "old.xml").write_text('<testsuites><testsuite><testcase classname="tests.test_a" name="t1" time="2"/>'
                                      '<testcase classname="tests.test_a" name="t2" time="1"/></testsuite></testsuites>')
    (tmp_path / "new.xml").write_text('<testsuites><testsuite><testcase classname="tests.test_a" name="t1" time="5"/>'
                                      '<testcase classname="tests.test_b" name="t3" time="4"/></testsuite></testsuites>')
    got = mod.compare(mod.test_seconds(tmp_path / "old.xml"), mod.test_seconds(tmp_path / "new.xml"))
    assert (got["common_tests"], got["common_old_s"], got["common_new_s"], got["only_new_s"]) == (1, 2.0, 5.0, 4.0)
    assert got["largest_changes_s"] == [["tests.test_a", 3.0]]


def test_recipe_compare_pairs_arms_by_training_seed(tmp_path):
    spec = importlib.util.spec_from_file_location("recipe_compare",
                                                  Path(__file__).parents[1] / "benchmarks/recipe_compare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    wins = {"a0": [1, 1, 0, 0], "a1": [1, 0, 0, 0], "b0": [1, 1, 1, 0], "b1": [1, 1, 0, 1]}
    for name, xs in wins.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "episodes.jsonl").write_text("".join(
            json.dumps({"task": "t" if i < 2 else "u", "seed": 500000 + i, "success": bool(x)}) + "\n"
            for i, x in enumerate(xs)))
    arms = {k: [mod.outcomes(tmp_path / f"{k}{s}") for s in (0, 1)] for k in ("a", "b")}
    res = mod.compare(arms, "a")
    assert res["arms"]["a"]["all"]["per_seed"] == [2, 1] and res["arms"]["b"]["t"]["per_seed"] == [2, 2]
    rows = {r["task"]: r for r in res["comparisons"]}
    # per seed, b - a over the four episodes: +1/4 and +2/4 -> +37.5 points, two groups (the training seeds)
    assert rows["all"]["diff"] == 37.5 and rows["all"]["seeds"] == 2 and rows["all"]["pairs"] == 8
    assert rows["t"]["diff"] == 25.0 and all(r["holm_p"] >= r["p"] for r in rows.values())
    assert "| b | t | +25.0 |" in mod.markdown(res, None)


def test_eval_cost_benchmark_splits_episode_time_into_actions_and_seconds_per_action(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("eval_cost", Path(__file__).parents[1] / "benchmarks/eval_cost.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    run = tmp_path / "evaluate" / "full-rlbench-0"
    run.mkdir(parents=True)
    recs = [{"task": "stack_cups", "n_actions": 4, "wall_time_s": 2.0, "success": True, "failure_cause": None},
            {"task": "stack_cups", "n_actions": 16, "wall_time_s": 6.0, "success": False, "failure_cause": "timeout"},
            {"task": "open_drawer", "n_actions": 2, "wall_time_s": 0.5, "success": True, "failure_cause": None}]
    (run / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    got = mod.main([f"a={tmp_path}"])["arms"]["a"]
    assert got["stack_cups"]["actions_per_episode"] == 10.0 and got["stack_cups"]["action_s"] == 0.4
    assert got["stack_cups"]["causes"] == {"timeout": 1} and got["all"]["episodes"] == 3
    assert json.loads(capsys.readouterr().out)["arms"]["a"]["open_drawer"]["episode_s"] == 0.5
    with pytest.raises(SystemExit):
        mod.main([f"b={tmp_path / 'empty'}"])
