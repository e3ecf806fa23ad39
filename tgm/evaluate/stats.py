"""Statistics over episode records: success per repeat, mean and standard deviation across repeats, per-setting
averages, failure breakdowns, and the average rank of variants across settings (Table II of the paper).

Pure functions on lists of record dicts or pandas DataFrames. Success rates are in percent (0-100), as in the
paper's tables. The standard deviation is across repeats (each repeat's rate over its E episodes) with
``ddof=1`` by default (the sample standard deviation); with a single repeat it is 0.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

KEY_COLUMNS = ("suite", "task", "setting", "repeat", "seed")


def records_frame(records) -> pd.DataFrame:
    """Records (dicts) -> DataFrame; fills ``setting`` from ``perturbation`` ('none' when unperturbed)."""
    df = pd.DataFrame(list(records)) if not isinstance(records, pd.DataFrame) else records.copy()
    if df.empty:
        return pd.DataFrame(columns=[*KEY_COLUMNS, "success"])
    if "setting" not in df:
        df["setting"] = df["perturbation"].fillna("none") if "perturbation" in df else "none"
    if "suite" not in df:
        df["suite"] = "rlbench"
    if "repeat" not in df:
        df["repeat"] = 0
    df["success"] = df["success"].astype(bool)
    return df


def _std(values, ddof: int) -> float:
    v = np.asarray(values, float)
    if len(v) <= ddof:
        return 0.0
    return float(np.std(v, ddof=ddof))


def success_by_repeat(records, by=("task", "setting")) -> pd.DataFrame:
    """One row per (by..., repeat): the success rate in percent and the episode count."""
    df = records_frame(records)
    by = list(by)
    g = df.groupby([*by, "repeat"], sort=True)["success"]
    out = pd.DataFrame({"success": g.mean() * 100.0, "episodes": g.size()}).reset_index()
    return out


def mean_std(records, by=("task", "setting"), ddof: int = 1) -> pd.DataFrame:
    """Per group: mean and std across repeats of the per-repeat success rate (percent), repeats, episodes."""
    per = success_by_repeat(records, by)
    rows = []
    for key, grp in per.groupby(list(by), sort=True):
        key = key if isinstance(key, tuple) else (key,)
        rows.append({**dict(zip(by, key)), "mean": float(grp["success"].mean()),
                     "std": _std(grp["success"], ddof), "repeats": int(len(grp)),
                     "episodes": int(grp["episodes"].sum())})
    return pd.DataFrame(rows, columns=[*by, "mean", "std", "repeats", "episodes"])


def setting_averages(records, ddof: int = 1) -> pd.DataFrame:
    """Per setting: the average over tasks. ``mean`` is the mean over tasks of each task's mean over repeats;
    ``std`` is across repeats of the task-averaged rate of each repeat."""
    per = success_by_repeat(records, ("task", "setting"))
    rows = []
    for setting, grp in per.groupby("setting", sort=True):
        per_repeat = grp.groupby("repeat")["success"].mean()
        per_task = grp.groupby("task")["success"].mean()
        rows.append({"setting": setting, "mean": float(per_task.mean()), "std": _std(per_repeat, ddof),
                     "tasks": int(len(per_task)), "repeats": int(len(per_repeat)),
                     "episodes": int(grp["episodes"].sum())})
    return pd.DataFrame(rows, columns=["setting", "mean", "std", "tasks", "repeats", "episodes"])


def overall(records, exclude_settings=(), ddof: int = 1) -> dict:
    """The average over all (task, setting) cells (excluding ``exclude_settings``): mean of the cells' means,
    and std across repeats of each repeat's cell-averaged rate."""
    per = success_by_repeat(records, ("task", "setting"))
    per = per[~per["setting"].isin(list(exclude_settings))]
    if per.empty:
        return {"mean": math.nan, "std": math.nan, "cells": 0, "episodes": 0}
    cells = per.groupby(["task", "setting"])["success"].mean()
    per_repeat = per.groupby("repeat")["success"].mean()
    return {"mean": float(cells.mean()), "std": _std(per_repeat, ddof), "cells": int(len(cells)),
            "episodes": int(per["episodes"].sum())}


def failure_breakdown(records, by=("task", "setting")) -> dict:
    """{'task/setting': {cause: count}} over unsuccessful episodes."""
    df = records_frame(records)
    df = df[~df["success"]]
    out: dict = {}
    if df.empty or "failure_cause" not in df:
        return out
    for key, grp in df.groupby(list(by), sort=True):
        key = key if isinstance(key, tuple) else (key,)
        out["/".join(map(str, key))] = {str(k): int(v) for k, v in grp["failure_cause"].value_counts().items()}
    return out


def rank_table(table: pd.DataFrame, higher_is_better: bool = True) -> pd.DataFrame:
    """Rank variants (rows) within each setting (column): 1 = best, ties share the average of their ranks,
    missing values stay missing."""
    return table.rank(axis=0, method="average", ascending=not higher_is_better, na_option="keep")


def average_rank(table: pd.DataFrame, higher_is_better: bool = True) -> pd.Series:
    """Average rank of each variant (row) across settings (columns), as in Table II; lower is better."""
    return rank_table(table, higher_is_better).mean(axis=1, skipna=True).rename("average_rank")


def variant_table(records, variant_col: str = "variant", setting_col: str = "setting") -> pd.DataFrame:
    """Records of several variants -> a variant x setting table of mean success (percent) over tasks."""
    df = records_frame(records)
    rows = {}
    for variant, grp in df.groupby(variant_col, sort=True):
        avg = setting_averages(grp)
        rows[variant] = dict(zip(avg[setting_col], avg["mean"]))
    return pd.DataFrame.from_dict(rows, orient="index")


def average_rank_from_records(records, variant_col: str = "variant") -> pd.Series:
    return average_rank(variant_table(records, variant_col))


def summarize(records, ddof: int = 1) -> dict:
    """The summary JSON body: per task and setting, per setting, per task, overall, failure causes."""
    df = records_frame(records)
    if df.empty:
        return {"unit": "percent", "episodes": 0, "cells": [], "settings": {}, "tasks": {},
                "overall": overall(df), "failures": {}}
    cells = mean_std(df, ("task", "setting"), ddof)
    settings = setting_averages(df, ddof)
    tasks = mean_std(df, ("task",), ddof)
    n_settings = df["setting"].nunique()
    out = {
        "unit": "percent", "std": f"across repeats, ddof={ddof}", "episodes": int(len(df)),
        "successes": int(df["success"].sum()),
        "cells": _clean(cells.to_dict(orient="records")),
        "settings": {r["setting"]: _clean({k: v for k, v in r.items() if k != "setting"})
                     for r in settings.to_dict(orient="records")},
        "tasks": {r["task"]: _clean({k: v for k, v in r.items() if k != "task"})
                  for r in tasks.to_dict(orient="records")},
        "overall": _clean(overall(df, ddof=ddof)),
        "failures": failure_breakdown(df),
        "mean_wall_time_s": float(df["wall_time_s"].mean()) if "wall_time_s" in df else None,
    }
    if n_settings > 1 and "none" in set(df["setting"]):
        out["perturbed_average"] = _clean(overall(df, exclude_settings=("none",), ddof=ddof))
    return out


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return None if math.isnan(f) else round(f, 4)
    return obj


# ----------------------------------------------------------------------------------------------------------
# Intervals and paired tests, clustered by training seed. Rates and differences are in PERCENT like everything
# above. The methods are the ones benchmarks/inference_calibration.py found calibrated at the study's size
# (3-8 training seeds, 20-100 episodes per task and seed): see docs/RESULTS.md's method note.
# ----------------------------------------------------------------------------------------------------------
ALPHA = 0.05                 # 95% intervals, two-sided tests, the family-wise level of the claims table
POWER = 0.8                  # the power the design calculator sizes a study for
REPRODUCED, CONTRADICTED, INCONCLUSIVE = "reproduced", "contradicted", "inconclusive at this size"


def wilson_interval(successes: int, n: float, alpha: float = ALPHA) -> tuple[float, float]:
    """The Wilson score interval of a success rate, in percent (statsmodels ``proportion_confint``,
    ``method="wilson"``); ``n`` may be an effective (non-integer) size; (nan, nan) without episodes."""
    if n <= 0:
        return (math.nan, math.nan)
    from statsmodels.stats.proportion import proportion_confint

    lo, hi = proportion_confint(successes, n, alpha=alpha, method="wilson")
    return (100.0 * float(lo), 100.0 * float(hi))


def _groups(groups) -> list[np.ndarray]:
    return [v for v in (np.asarray(list(g), float).ravel() for g in groups) if v.size]


def _t(df: float, q: float) -> float:
    from scipy.stats import t

    return float(t.ppf(q, df))


def _effective_wilson(p: float, n_binomial: float, between: float, seeds: int,
                      alpha: float) -> tuple[float, float]:
    """Wilson at the effective size n / deff, deff = max(1, between-seed variance / binomial variance of the
    estimate), with Korn and Graubard's degrees-of-freedom factor (z / t_{seeds-1})^2 where deff > 1."""
    from scipy.stats import norm

    binomial = p * (1 - p) / n_binomial
    deff = max(1.0, between / binomial) if binomial > 0 else 1.0
    n = n_binomial / deff
    if deff > 1:
        n *= (norm.ppf(1 - alpha / 2) / _t(seeds - 1, 1 - alpha / 2)) ** 2
    return wilson_interval(p * n, n, alpha)


def success_interval(groups, alpha: float = ALPHA) -> tuple[float, float]:
    """The 95% interval (percent) of a cell's success rate from its 0/1 episode outcomes, one group per training
    seed: Wilson over the episodes with one training seed; with several, Wilson at the effective size (the
    design effect of the between-seed variance, with Korn-Graubard's t_{seeds-1} factor where it is > 1). The
    between-seed variance of the pooled rate is the cluster-robust one: S/(S-1) sum n_s^2 (p_s - p)^2 / N^2."""
    gs = _groups(groups)
    if not gs:
        return (math.nan, math.nan)
    k, n = sum(float(g.sum()) for g in gs), sum(g.size for g in gs)
    if len(gs) == 1:
        return wilson_interval(k, n, alpha)
    p, s = k / n, len(gs)
    between = s / (s - 1) * sum(g.size ** 2 * (g.mean() - p) ** 2 for g in gs) / n ** 2
    return _effective_wilson(p, n, between, s, alpha)


def average_interval(cells, alpha: float = ALPHA) -> tuple[float, float]:
    """The 95% interval (percent) of the equally weighted average of several cells' success rates whose episode
    counts differ (e.g. a settings average: 25 unperturbed episodes per task against 4 perturbed ones).
    ``cells``: per cell, one group of 0/1 outcomes per training seed (the same seeds in every cell). As
    ``success_interval``: Wilson at the average's binomial size K^2 / sum(1 / N_k), divided by the design effect
    of the between-seed variance of the average. (nan, nan) when a cell has no episodes in some seed."""
    seeds = {len(c) for c in cells}
    if not cells or len(seeds) != 1:
        return (math.nan, math.nan)
    s = seeds.pop()
    groups = [[np.asarray(list(g), float).ravel() for g in c] for c in cells]
    if any(g.size == 0 for c in groups for g in c):
        return (math.nan, math.nan)
    k = len(cells)
    sizes = [sum(g.size for g in c) for c in groups]
    rates = [sum(g.sum() for g in c) / n for c, n in zip(groups, sizes)]
    avg = float(np.mean(rates))
    n_binomial = k * k / sum(1 / n for n in sizes)
    if s == 1:
        return wilson_interval(avg * n_binomial, n_binomial, alpha)
    # linearised: seed s's contribution to the average, sum_k (n_ks (p_ks - p_k) / N_k) / K
    contrib = [sum(c[i].size * (c[i].mean() - p) / n for c, p, n in zip(groups, rates, sizes)) / k
               for i in range(s)]
    between = s / (s - 1) * float(np.sum(np.square(contrib)))
    return _effective_wilson(avg, n_binomial, between, s, alpha)


def mcnemar_exact(x, y) -> dict:
    """Exact McNemar test (statsmodels ``mcnemar(..., exact=True)``) of paired 0/1 outcomes ``x`` (e.g. full)
    and ``y`` (a variant): ``n``, ``n10`` (x succeeded, y failed), ``n01`` (x failed, y succeeded), ``pvalue``
    (two-sided; 1.0 without discordant pairs)."""
    from statsmodels.stats.contingency_tables import mcnemar

    x, y = np.asarray(x, bool).ravel(), np.asarray(y, bool).ravel()
    if x.shape != y.shape:
        raise ValueError(f"paired outcomes of different lengths: {x.size} and {y.size}")
    n11, n10 = int((x & y).sum()), int((x & ~y).sum())
    n01, n00 = int((~x & y).sum()), int((~x & ~y).sum())
    p = float(mcnemar([[n11, n10], [n01, n00]], exact=True).pvalue) if x.size else math.nan
    return {"n": int(x.size), "n11": n11, "n10": n10, "n01": n01, "n00": n00, "pvalue": p}


def claim_verdict(ci: tuple[float, float], pvalue: float | None = None, alpha: float = ALPHA) -> str:
    """The verdict on a claim "A beats B" from the 95% interval of (A - B), never from the point estimate:
    entirely above 0 -> reproduced, entirely below 0 -> contradicted, else inconclusive at this size. Where a
    test's p is given (in the claims table: Holm-adjusted over the family), a verdict also needs p < alpha: the
    interval and the test must agree."""
    lo, hi = ci
    if lo is None or hi is None or math.isnan(lo) or math.isnan(hi):
        return INCONCLUSIVE
    sure = pvalue is None or (not math.isnan(pvalue) and pvalue < alpha)
    if lo > 0 and sure:
        return REPRODUCED
    if hi < 0 and sure:
        return CONTRADICTED
    return INCONCLUSIVE


def _paired_arrays(groups):
    xs, ys = [], []
    for x, y in groups:
        x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
        if x.shape != y.shape:
            raise ValueError(f"paired outcomes of different lengths: {x.size} and {y.size}")
        if x.size:
            xs.append(x)
            ys.append(y)
    return xs, ys


def paired_comparison(groups, alpha: float = ALPHA) -> dict:
    """Variant versus reference on shared evaluation episodes. ``groups``: one ``(x, y)`` per training seed, the
    reference's (x, e.g. full) and the variant's (y) 0/1 outcomes on the same episodes, in the same order.

    With two or more training seeds the unit of inference is the training seed: ``diff`` (y - x, points) is the
    pooled mean difference (a GEE with identity link), its variance the cluster-robust one with the S/(S-1)
    factor -- with seeds of equal size exactly the paired t test on the per-seed mean differences, i.e. the GEE
    with the Kauermann-Carroll sandwich -- and ``ci``/``pvalue`` use t with S-1 df; where every seed's mean
    difference is the same (discrete data at few episodes: a variance of exactly 0), the episodes' own variance
    stands in. With one training seed the pairs are
    the unit (t over pairs, conditional on that policy) and ``pvalue`` is the exact McNemar test.

    Also: ``n`` (pairs), ``x_rate``/``y_rate``, ``se``, ``df``, ``cluster``, ``n10``/``n01`` and McNemar's p of
    all pairs pooled (``mcnemar_p``, shown for reference, not used with several seeds), ``within_var`` (the
    per-pair variance of y - x within a seed, fraction^2), ``between_var`` (the seed-by-variant variance of a
    seed's mean difference beyond its episodes', fraction^2; nan with one seed), ``pairs_per_seed`` and
    ``verdict`` on the claim "x beats y" (unadjusted; the claims table adjusts over its family)."""
    xs, ys = _paired_arrays(groups)
    if not xs:
        return {"n": 0, "x_rate": math.nan, "y_rate": math.nan, "diff": math.nan, "ci": (math.nan, math.nan),
                "se": math.nan, "df": math.nan, "pvalue": math.nan, "mcnemar_p": math.nan, "n10": 0, "n01": 0,
                "verdict": INCONCLUSIVE, "groups": 0, "cluster": None, "within_var": math.nan,
                "between_var": math.nan, "pairs_per_seed": 0}
    from scipy.stats import t as student_t

    x, y = np.concatenate(xs), np.concatenate(ys)
    test = mcnemar_exact(x, y)
    ds = [b - a for a, b in zip(xs, ys)]
    d = np.concatenate(ds)
    n, s = d.size, len(ds)
    est = float(d.mean())
    within = (float(sum(((g - g.mean()) ** 2).sum() for g in ds) / (n - s)) if n > s else 0.0)
    if s >= 2:
        var = s / (s - 1) * sum(g.size ** 2 * (g.mean() - est) ** 2 for g in ds) / n ** 2
        between = max(0.0, var * s - within / (n / s))
        var, df, cluster = (var if var > 0 else within / n), s - 1, "training seed"
    else:
        var = float(d.var(ddof=1)) / n if n > 1 else 0.0
        between, df, cluster = math.nan, max(n - 1, 1), "episode"
    se = math.sqrt(var)
    q = _t(df, 1 - alpha / 2)
    ci = (100.0 * (est - q * se), 100.0 * (est + q * se))
    if s == 1:
        p = test["pvalue"]
    elif se > 0:
        p = float(2 * student_t.sf(abs(est) / se, df))
    else:
        p = 1.0 if est == 0 else 0.0
    return {"n": n, "x_rate": 100.0 * float(x.mean()), "y_rate": 100.0 * float(y.mean()), "diff": 100.0 * est,
            "ci": ci, "se": 100.0 * se, "df": df, "pvalue": p, "mcnemar_p": test["pvalue"], "n10": test["n10"],
            "n01": test["n01"], "verdict": claim_verdict((-ci[1], -ci[0]), p, alpha), "groups": s,
            "cluster": cluster, "within_var": within, "between_var": between, "pairs_per_seed": n / s}


def one_sided_bound(r: dict, upper: bool, alpha: float = ALPHA) -> float:
    """The one-sided (1 - alpha) bound (points) of a ``paired_comparison``'s difference y - x: the equivalence
    half of a TOST against an effect of a given size."""
    q = _t(r["df"], 1 - alpha)
    return r["diff"] + q * r["se"] if upper else r["diff"] - q * r["se"]


def adjust(pvalues, method: str = "holm") -> list[float]:
    """Family-wise adjusted p-values (statsmodels ``multipletests``: "holm", or "fdr_bh" for Benjamini-Hochberg)
    over the finite ones; nan stays nan and is not in the family."""
    from statsmodels.stats.multitest import multipletests

    p = [float("nan") if v is None else float(v) for v in pvalues]
    have = [i for i, v in enumerate(p) if not math.isnan(v)]
    out = [math.nan] * len(p)
    if have:
        adj = multipletests([p[i] for i in have], alpha=ALPHA, method=method)[1]
        for i, v in zip(have, adj):
            out[i] = float(v)
    return out


def detection_power(delta: float, seeds: int, pairs: float, within: float, between: float,
                    alpha: float = ALPHA) -> float:
    """Power of the two-sided seed-level t test (S - 1 df, level ``alpha``) to detect a difference ``delta``
    (fraction) with ``seeds`` training seeds of ``pairs`` paired episodes each, when a seed's mean difference
    varies by ``between + within / pairs`` (the noncentral t)."""
    from scipy.stats import nct

    if seeds < 2:
        return math.nan
    var = between + within / pairs if pairs else math.inf
    if var <= 0:
        return 1.0 if delta else alpha
    df, ncp = seeds - 1, abs(delta) / math.sqrt(var / seeds)
    q = _t(df, 1 - alpha / 2)
    p = float(nct.sf(q, df, ncp) + nct.cdf(-q, df, ncp))
    return p if math.isfinite(p) else 1.0          # scipy's nct gives nan far out in the tail (ncp >> q)


def detection_design(delta: float, r: dict, alpha: float = ALPHA, power: float = POWER,
                     max_seeds: int = 50, max_pairs: int = 100_000) -> dict:
    """The design calculator: from a ``paired_comparison`` with several training seeds (its within-seed and
    seed-by-variant variances), the paired episodes per seed that detect ``delta`` (points) with ``power`` at
    this many seeds (``pairs``: None where no number can -- the seed variance alone keeps the power below
    ``power``), and the training seeds that do at this many pairs per seed (``seeds``: None beyond
    ``max_seeds``). ``power_now``: the power of the design at hand. Empty with one training seed (no estimate
    of the seed variance)."""
    s, m = int(r.get("groups") or 0), float(r.get("pairs_per_seed") or 0)
    if s < 2 or math.isnan(r["within_var"]) or delta is None or delta == 0:
        return {}
    dl, w, b = delta / 100.0, r["within_var"], r["between_var"]

    def pw(seeds, pairs):
        return detection_power(dl, seeds, pairs, w, b, alpha)

    pairs = None
    if pw(s, max_pairs) >= power:
        lo, hi = 1, max_pairs
        while lo < hi:                                   # power rises with the pairs per seed
            mid = (lo + hi) // 2
            lo, hi = (lo, mid) if pw(s, mid) >= power else (mid + 1, hi)
        pairs = lo
    seeds = next((k for k in range(2, max_seeds + 1) if pw(k, m) >= power), None)
    return {"pairs": pairs, "seeds": seeds, "at_seeds": s, "at_pairs": int(round(m)), "power_now": pw(s, m),
            "alpha": alpha}
