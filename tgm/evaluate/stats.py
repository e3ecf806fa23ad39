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
# Intervals and paired tests. Rates and differences are in PERCENT like everything above; the intervals and
# the test come from statsmodels, the bootstraps are numpy with a fixed seed (a report compiles to the same
# bytes every time).
# ----------------------------------------------------------------------------------------------------------
ALPHA = 0.05                 # 95% intervals, two-sided tests
POWER = 0.8                  # the power the "pairs that would settle it" figure is sized for
BOOTSTRAP_SAMPLES = 4000
BOOTSTRAP_SEED = 0
REPRODUCED, CONTRADICTED, INCONCLUSIVE = "reproduced", "contradicted", "inconclusive at this size"


def wilson_interval(successes: int, n: int, alpha: float = ALPHA) -> tuple[float, float]:
    """The Wilson score interval of a success rate, in percent (statsmodels ``proportion_confint``,
    ``method="wilson"``); (nan, nan) without episodes."""
    if n <= 0:
        return (math.nan, math.nan)
    from statsmodels.stats.proportion import proportion_confint

    lo, hi = proportion_confint(int(successes), int(n), alpha=alpha, method="wilson")
    return (100.0 * float(lo), 100.0 * float(hi))


def _value_groups(groups) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Each non-empty group of values -> (distinct values, their frequencies, group size)."""
    out = []
    for g in groups:
        v = np.asarray(list(g), float).ravel()
        if v.size:
            vals, counts = np.unique(v, return_counts=True)
            out.append((vals, counts / v.size, int(v.size)))
    return out


def hierarchical_bootstrap(groups, alpha: float = ALPHA, n_boot: int = BOOTSTRAP_SAMPLES,
                           seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile interval of the pooled mean of ``groups`` (one sequence of values per training seed, e.g.
    0/1 episode outcomes or paired differences): each bootstrap sample draws as many groups as there are, with
    replacement, then, within each drawn group, as many values as it holds, with replacement; the statistic is
    the mean over every drawn value. With a single group this is the ordinary bootstrap over its values.

    Drawing ``n_g`` values with replacement from a group is a multinomial draw over its distinct values, and a
    group drawn ``m`` times contributes a multinomial draw of ``m * n_g``, which is how it is computed (exactly
    that distribution, without a Python loop over samples). Returns (nan, nan) without values."""
    gs = _value_groups(groups)
    if not gs:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(gs), size=(n_boot, len(gs)))
    times = np.stack([(picks == g).sum(axis=1) for g in range(len(gs))], axis=1)     # (n_boot, groups)
    total, count = np.zeros(n_boot), np.zeros(n_boot)
    for g, (vals, probs, size) in enumerate(gs):
        draws = rng.multinomial(times[:, g] * size, probs)                            # (n_boot, values)
        total += draws @ vals
        count += times[:, g] * size
    stat = total / count
    lo, hi = np.quantile(stat, [alpha / 2, 1 - alpha / 2])
    return (float(lo), float(hi))


def success_interval(groups, alpha: float = ALPHA, n_boot: int = BOOTSTRAP_SAMPLES,
                     seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """The 95% interval (percent) of a cell's success rate from its 0/1 episode outcomes, one group per training
    seed: Wilson over the episodes with one training seed; with several, the hierarchical bootstrap (resample
    seeds, then episodes within each), so the interval covers the training-seed variance too, widened to at least
    the pooled episodes' Wilson interval (a bootstrap of 0/60 successes is [0, 0])."""
    gs = [np.asarray(list(g), float).ravel() for g in groups]
    gs = [g for g in gs if g.size]
    if not gs:
        return (math.nan, math.nan)
    w_lo, w_hi = wilson_interval(int(sum(g.sum() for g in gs)), int(sum(g.size for g in gs)), alpha)
    if len(gs) == 1:
        return (w_lo, w_hi)
    lo, hi = hierarchical_bootstrap(gs, alpha, n_boot, seed)
    return (min(100.0 * lo, w_lo), max(100.0 * hi, w_hi))


def average_interval(cells, alpha: float = ALPHA, n_boot: int = BOOTSTRAP_SAMPLES,
                     seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """The 95% interval (percent) of the equally weighted average of several cells' success rates whose episode
    counts differ (e.g. a settings average: 25 unperturbed episodes per task against 4 perturbed ones).
    ``cells``: per cell, one group of 0/1 outcomes per training seed (the same seeds in every cell). Each
    bootstrap sample draws the training seeds with replacement, then, in every cell apart, as many episodes as
    the cell holds in each drawn seed (a binomial draw at that seed's rate); the statistic is the mean of the
    cells' rates, as the average is. (nan, nan) when a cell has no episodes in some seed."""
    seeds = {len(c) for c in cells}
    if not cells or len(seeds) != 1:
        return (math.nan, math.nan)
    n_seeds = seeds.pop()
    sizes = np.array([[len(list(g)) for g in c] for c in cells])                         # (cells, seeds)
    if (sizes == 0).any():
        return (math.nan, math.nan)
    rates = np.array([[float(np.mean(list(g))) for g in c] for c in cells])
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n_seeds, size=(n_boot, n_seeds))
    times = np.stack([(picks == s).sum(axis=1) for s in range(n_seeds)], axis=1)         # (n_boot, seeds)
    avg = np.zeros(n_boot)
    for k in range(len(cells)):
        n = times * sizes[k]                                                              # (n_boot, seeds)
        avg += rng.binomial(n, rates[k]).sum(axis=1) / n.sum(axis=1)
    lo, hi = np.quantile(avg / len(cells), [alpha / 2, 1 - alpha / 2])
    return (100.0 * float(lo), 100.0 * float(hi))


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


def pairs_to_settle(n10: int, n01: int, n: int, alpha: float = ALPHA, power: float = POWER) -> int | None:
    """Paired episodes a McNemar test needs to detect the observed difference at level ``alpha`` with ``power``
    (Connor 1987), taking the observed discordant rates as the truth:

        p10 = n10 / n,  p01 = n01 / n,  psi = p10 + p01 (discordant rate),  delta = p10 - p01
        N = (z_{1-alpha/2} * sqrt(psi) + z_{power} * sqrt(psi - delta^2))^2 / delta^2

    rounded up, and at least ``n + 1`` (it is quoted only where the ``n`` pairs at hand did not settle the
    question). None where no difference was observed (delta = 0: no size settles it at these rates). Training
    seed variance is not in this formula; with several seeds it is a lower bound."""
    if n <= 0 or n10 == n01:
        return None
    from scipy.stats import norm

    p10, p01 = n10 / n, n01 / n
    psi, delta = p10 + p01, p10 - p01
    za, zb = norm.ppf(1 - alpha / 2), norm.ppf(power)
    need = (za * math.sqrt(psi) + zb * math.sqrt(max(0.0, psi - delta * delta))) ** 2 / (delta * delta)
    return max(math.ceil(need - 1e-9), n + 1)


def claim_verdict(ci: tuple[float, float], pvalue: float | None = None, alpha: float = ALPHA) -> str:
    """The verdict on a claim "A beats B" from the 95% interval of (A - B), never from the point estimate:
    entirely above 0 -> reproduced, entirely below 0 -> contradicted, else inconclusive at this size.

    Where the exact paired test is given, a verdict also needs ``pvalue < alpha``: on a handful of pairs the
    percentile bootstrap is too narrow (3 discordant pairs of 8, all one way: the bootstrap interval excludes 0,
    the exact McNemar p is 0.25), and such a cell must read inconclusive."""
    lo, hi = ci
    if lo is None or hi is None or math.isnan(lo) or math.isnan(hi):
        return INCONCLUSIVE
    sure = pvalue is None or (not math.isnan(pvalue) and pvalue < alpha)
    if lo > 0 and sure:
        return REPRODUCED
    if hi < 0 and sure:
        return CONTRADICTED
    return INCONCLUSIVE


def paired_comparison(groups, alpha: float = ALPHA, n_boot: int = BOOTSTRAP_SAMPLES,
                      seed: int = BOOTSTRAP_SEED) -> dict:
    """Variant versus reference on shared evaluation seeds. ``groups``: one ``(x, y)`` per training seed, the
    reference's (x, e.g. full) and the variant's (y) 0/1 outcomes on the same episodes, in the same order.

    Returns ``n`` (pairs), ``x_rate``/``y_rate`` (percent), ``diff`` = y - x (points) with its 95% ``ci``
    (the paired bootstrap: training seeds, then pairs within each; over pairs alone with one seed), the exact
    McNemar test of all pairs pooled (``pvalue``, ``n10``, ``n01``), ``verdict`` on the claim "x beats y"
    (``claim_verdict`` of x - y) and ``n_needed`` (``pairs_to_settle``, only when inconclusive)."""
    xs, ys, diffs = [], [], []
    for x, y in groups:
        x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
        if x.shape != y.shape:
            raise ValueError(f"paired outcomes of different lengths: {x.size} and {y.size}")
        if x.size:
            xs.append(x)
            ys.append(y)
            diffs.append(y - x)
    if not xs:
        return {"n": 0, "x_rate": math.nan, "y_rate": math.nan, "diff": math.nan, "ci": (math.nan, math.nan),
                "pvalue": math.nan, "n10": 0, "n01": 0, "verdict": INCONCLUSIVE, "n_needed": None, "groups": 0}
    x, y = np.concatenate(xs), np.concatenate(ys)
    test = mcnemar_exact(x, y)
    lo, hi = hierarchical_bootstrap(diffs, alpha, n_boot, seed)
    ci = (100.0 * lo, 100.0 * hi)
    verdict = claim_verdict((-ci[1], -ci[0]), test["pvalue"], alpha)
    return {"n": test["n"], "x_rate": 100.0 * float(x.mean()), "y_rate": 100.0 * float(y.mean()),
            "diff": 100.0 * float((y - x).mean()), "ci": ci, "pvalue": test["pvalue"], "n10": test["n10"],
            "n01": test["n01"], "verdict": verdict, "groups": len(xs),
            "n_needed": pairs_to_settle(test["n10"], test["n01"], test["n"], alpha) if verdict == INCONCLUSIVE
            else None}
