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
