"""Calibration of the report's inference at the study's size, by simulation. Prints one JSON line.

The data are made the way the study makes them: S training seeds, T tasks, m evaluation episodes per task and
seed, and two policies per seed (full and a variant) evaluated on the SAME episodes. On the logit scale

    full:    mu_t + b_s + e_sti - (u_s + beta) / 2        variant: mu_t + b_s + e_sti + (u_s + beta) / 2

with mu_t the task's base rate (tasks spread over +-0.5 logit around the cell's rate), b_s ~ N(0, sd) the
training seed, u_s ~ N(0, sd) the seed-by-variant effect, e_sti ~ N(0, 1) the episode (shared by the pair) and
beta the variant's effect: 0 for the type-I error (the marginal rates are then equal by symmetry), BETA for the
coverage, whose true marginal difference is integrated numerically. The estimand is the difference a new
training seed would show on new episodes (the claim is about the method, not these seeds).

Methods of the difference (variant - full, pooled over the claim's pairs):
  pooled_mcnemar_bootstrap  the report before issue 26: percentile bootstrap over seeds then pairs; the verdict
                            also needs the exact McNemar p of all pairs pooled < 0.05
  gee_sandwich_z            GEE (identity link, clustered by training seed) with the plain sandwich, normal
  gee_mancl_derouen_t       GEE with statsmodels' bias-reduced (Mancl-DeRouen) sandwich, t with S-1 df: with
                            seeds of equal size its variance is seed_t's times S / (S - 1)
  seed_t                    GEE with the Kauermann-Carroll sandwich and t with S-1 df: with seeds of equal size,
                            exactly the paired t test on the per-seed mean differences; where every seed's
                            mean difference is the same (discrete data, few episodes), the episodes' own error
                            (tgm.evaluate.stats.seed_difference; tests/test_stats.py checks it against
                            statsmodels' GEE)
Methods of one policy's cell (full's success rate):
  bootstrap_union_wilson    before issue 26: the seeds-then-episodes bootstrap widened to the pooled Wilson
  wilson                    Wilson over the pooled episodes (seeds ignored)
  wilson_deff               Wilson at the effective size n / deff, deff = max(1, between-seed / binomial variance)
  wilson_deff_t             the same with the Korn-Graubard degrees-of-freedom factor (z / t_{S-1})^2 on n / deff
                            where deff > 1 (tgm.evaluate.stats.success_interval)

Usage: python benchmarks/inference_calibration.py [--replicates 400] [--quick] [--out FILE]
       python benchmarks/inference_calibration.py --confirm FILE [--confirm-replicates 3000]   (the second stage)
       python benchmarks/inference_calibration.py --markdown docs/results/inference_calibration.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time

import numpy as np
from scipy.special import expit, logit
from scipy.stats import binom, norm, t as student_t

SEEDS, EPISODES, RATES, SDS, TASKS = (3, 5, 8), (20, 50, 100), (0.05, 0.2, 0.5, 0.8, 0.95), (0.0, 0.3, 0.6), (1, 4)
QUICK = dict(seeds=(3,), episodes=(20,), rates=(0.5,), sds=(0.0, 0.6), tasks=(1,))
BETA, EPISODE_SD, ALPHA, BOOT = 0.6, 1.0, 0.05, 1000
COVERAGE_BAND, TYPE_I_MAX = (0.93, 0.97), 0.06
DIFF_METHODS = ("pooled_mcnemar_bootstrap", "gee_sandwich_z", "gee_mancl_derouen_t", "seed_t")
CELL_METHODS = ("bootstrap_union_wilson", "wilson", "wilson_deff", "wilson_deff_t")


def task_means(rate: float, tasks: int) -> np.ndarray:
    return logit(rate) + (np.linspace(-0.5, 0.5, tasks) if tasks > 1 else np.zeros(1))


def simulate(rng, reps: int, seeds: int, tasks: int, m: int, rate: float, sd: float, beta: float):
    """(full, variant) 0/1 outcomes, each (reps, seeds, tasks * m)."""
    mu = task_means(rate, tasks)[None, None, :, None]
    b = rng.normal(0, sd, (reps, seeds, 1, 1))
    u = rng.normal(0, sd, (reps, seeds, 1, 1))
    e = rng.normal(0, EPISODE_SD, (reps, seeds, tasks, m))
    base = mu + b + e
    x = rng.random(base.shape) < expit(base - (u + beta) / 2)
    y = rng.random(base.shape) < expit(base + (u + beta) / 2)
    return x.reshape(reps, seeds, -1).astype(float), y.reshape(reps, seeds, -1).astype(float)


def truth(rate: float, sd: float, tasks: int, beta: float, draws: int = 400_000) -> tuple[float, float]:
    """The marginal (full rate, variant - full difference) of a new seed on new episodes, by Monte Carlo."""
    rng = np.random.default_rng(12345)
    b, u, e = rng.normal(0, sd, draws), rng.normal(0, sd, draws), rng.normal(0, EPISODE_SD, draws)
    full = [expit(mu + b + e - (u + beta) / 2).mean() for mu in task_means(rate, tasks)]
    var = [expit(mu + b + e + (u + beta) / 2).mean() for mu in task_means(rate, tasks)]
    return float(np.mean(full)), float(np.mean(var) - np.mean(full))


def _hier_boot(rng, v: np.ndarray, boot: int) -> tuple[np.ndarray, np.ndarray]:
    """Percentile interval of the pooled mean of v (reps, seeds, n) with values in {-1, 0, 1} (or {0, 1}):
    seeds with replacement, then values within each drawn seed (binomial draws of the +1 and -1 counts)."""
    reps, seeds, n = v.shape
    p_pos, p_neg = (v > 0).mean(2), (v < 0).mean(2)                       # (reps, seeds)
    picks = rng.integers(0, seeds, (reps, boot, seeds))
    times = np.stack([(picks == s).sum(2) for s in range(seeds)], 2)      # (reps, boot, seeds)
    trials = times * n
    pos = rng.binomial(trials, p_pos[:, None, :])
    rest = np.clip(1 - p_pos, 1e-12, None)
    neg = rng.binomial(trials - pos, np.clip(p_neg / rest, 0, 1)[:, None, :])
    stat = (pos - neg).sum(2) / trials.sum(2)
    lo, hi = np.quantile(stat, [ALPHA / 2, 1 - ALPHA / 2], axis=1)
    return lo, hi


def diff_methods(rng, x, y, boot: int) -> dict:
    """Per method: (lo, hi, reject) over the replicates."""
    d = y - x
    reps, seeds, n = d.shape
    est = d.mean((1, 2))
    ds = d.mean(2)                                                       # per-seed mean differences
    out = {}
    if boot:                                   # boot=0: the report's methods alone (the confirmation runs)
        lo, hi = _hier_boot(rng, d, boot)
        n10, n01 = (d < 0).sum((1, 2)), (d > 0).sum((1, 2))
        k = n10 + n01
        p = np.where(k > 0, np.minimum(1.0, 2 * binom.cdf(np.minimum(n10, n01), np.maximum(k, 1), 0.5)), 1.0)
        out["pooled_mcnemar_bootstrap"] = (lo, hi, ((lo > 0) | (hi < 0)) & (p < ALPHA))
    ss = ((ds - est[:, None]) ** 2).sum(1)
    se_z = np.sqrt(ss) / seeds                                           # plain sandwich
    z = norm.ppf(1 - ALPHA / 2)
    out["gee_sandwich_z"] = (est - z * se_z, est + z * se_z, np.abs(est) > z * se_z)
    se_kc = np.sqrt(ss / (seeds * (seeds - 1)))                          # Kauermann-Carroll = s / sqrt(S)
    tq = student_t.ppf(1 - ALPHA / 2, seeds - 1)
    within = ((d - ds[:, :, None]) ** 2).sum((1, 2)) / (seeds * n - seeds)
    se_t = np.where(se_kc > 0, se_kc, np.sqrt(within / (seeds * n)))     # seeds all alike: the episodes'
    out["seed_t"] = (est - tq * se_t, est + tq * se_t, np.abs(est) > tq * se_t)
    se_md = se_kc * np.sqrt(seeds / (seeds - 1))
    out["gee_mancl_derouen_t"] = (est - tq * se_md, est + tq * se_md, np.abs(est) > tq * se_md)
    return out


def _wilson(p, n, z):
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return centre - half, centre + half


def cell_methods(rng, x, boot: int) -> dict:
    reps, seeds, n = x.shape
    p = x.mean((1, 2))
    ps = x.mean(2)
    z = norm.ppf(1 - ALPHA / 2)
    out = {}
    wlo, whi = _wilson(p, seeds * n, z)
    out["wilson"] = (wlo, whi)
    if boot:
        lo, hi = _hier_boot(rng, x, boot)
        out["bootstrap_union_wilson"] = (np.minimum(lo, wlo), np.maximum(hi, whi))
    deff = design_effect(ps, p, n)
    n_eff = seeds * n / deff
    out["wilson_deff"] = _wilson(p, n_eff, z)
    kg = np.where(deff > 1, (z / student_t.ppf(1 - ALPHA / 2, seeds - 1)) ** 2, 1.0)
    out["wilson_deff_t"] = _wilson(p, n_eff * kg, z)
    return out


def design_effect(ps, p, n):
    """max(1, the between-seed variance of the pooled rate / its binomial variance) (as stats.success_interval)."""
    seeds = ps.shape[1]
    between = ((ps - p[:, None]) ** 2).sum(1) / (seeds * (seeds - 1))
    binomial = p * (1 - p) / (seeds * n)
    return np.where(binomial > 0, np.maximum(1.0, between / np.where(binomial > 0, binomial, 1)), 1.0)


def run_cell(rng, reps: int, seeds: int, tasks: int, m: int, rate: float, sd: float, boot: int) -> dict:
    row = dict(seeds=seeds, tasks=tasks, episodes=m, rate=rate, sd=sd)
    x0, y0 = simulate(rng, reps, seeds, tasks, m, rate, sd, 0.0)
    null = diff_methods(rng, x0, y0, boot)
    x1, y1 = simulate(rng, reps, seeds, tasks, m, rate, sd, BETA)
    full_rate, delta = truth(rate, sd, tasks, BETA)
    alt = diff_methods(rng, x1, y1, boot)
    cells = cell_methods(rng, x1, boot)
    for name in (m for m in DIFF_METHODS if m in alt):
        lo, hi, _ = alt[name]
        row[name] = dict(coverage=round(float(((lo <= delta) & (delta <= hi)).mean()), 4),
                         type_I=round(float(null[name][2].mean()), 4))
    for name in (m for m in CELL_METHODS if m in cells):
        lo, hi = cells[name]
        row["cell_" + name] = dict(coverage=round(float(((lo <= full_rate) & (full_rate <= hi)).mean()), 4))
    row["true_difference"], row["true_full_rate"] = round(delta, 4), round(full_rate, 4)
    return row


def summarize(rows: list[dict], reps: int) -> dict:
    out = {}
    lo_band, hi_band = COVERAGE_BAND
    for name in [*DIFF_METHODS, *("cell_" + c for c in CELL_METHODS)]:
        cov = np.array([r[name]["coverage"] for r in rows])
        s = dict(coverage_min=float(cov.min()), coverage_max=float(cov.max()), coverage_mean=round(float(cov.mean()), 4),
                 cells_coverage_outside_band=int(((cov < lo_band) | (cov > hi_band)).sum()),
                 worst_coverage_cell={k: rows[int(cov.argmin())][k] for k in ("seeds", "tasks", "episodes", "rate", "sd")})
        if "type_I" in rows[0][name]:
            t1 = np.array([r[name]["type_I"] for r in rows])
            s.update(type_I_max=float(t1.max()), type_I_mean=round(float(t1.mean()), 4),
                     cells_type_I_over=int((t1 > TYPE_I_MAX).sum()),
                     worst_type_I_cell={k: rows[int(t1.argmax())][k] for k in ("seeds", "tasks", "episodes", "rate", "sd")})
        out[name] = s
    # what Monte Carlo noise alone gives an exactly calibrated method at this many replicates: cells outside the
    # band, cells over the type-I limit (their binomial tail probabilities times the cells)
    k = np.arange(reps + 1) / reps
    pmf = binom.pmf(np.arange(reps + 1), reps, 1 - ALPHA)
    outside = float(pmf[(k < lo_band - 1e-9) | (k > hi_band + 1e-9)].sum())
    over = float(binom.sf(np.floor(TYPE_I_MAX * reps + 1e-9), reps, ALPHA))
    return dict(methods=out, mc_se_at_95=round(float(np.sqrt(0.95 * 0.05 / reps)), 4),
                calibrated_by_noise=dict(cells_coverage_outside_band=round(outside * len(rows), 1),
                                         cells_type_I_over=round(over * len(rows), 1)))


KEYS = ("seeds", "tasks", "episodes", "rate", "sd")
CHOSEN = {"seed_t": True, "cell_wilson_deff_t": False}      # the report's methods (True: has a type-I error)


def confirm(result: dict, reps: int, seed: int) -> dict:
    """Every cell where a method the report uses falls outside the band (or over the type-I limit) at the first
    stage's replicates, simulated again with ``reps`` (the report's methods alone: no bootstrap)."""
    rng = np.random.default_rng(seed)
    lo_band, hi_band = COVERAGE_BAND
    flagged = [c for c in result["cells"] if any(
        not lo_band <= c[m]["coverage"] <= hi_band or (t1 and c[m]["type_I"] > TYPE_I_MAX) for m, t1 in CHOSEN.items())]
    rows = [run_cell(rng, reps, *(c[k] for k in ("seeds", "tasks", "episodes", "rate", "sd")), 0) for c in flagged]
    out = {}
    for m, t1 in CHOSEN.items():
        cov = [r[m]["coverage"] for r in rows]
        bad = [dict(**{k: r[k] for k in KEYS}, **r[m]) for r in rows
               if not lo_band <= r[m]["coverage"] <= hi_band or (t1 and r[m]["type_I"] > TYPE_I_MAX)]
        out[m] = dict(coverage_min=min(cov), coverage_max=max(cov), still_outside=bad,
                      **({"type_I_max": max(r[m]["type_I"] for r in rows)} if t1 else {}))
    return dict(replicates=reps, seed=seed, cells=len(rows), mc_se_at_95=round(float(np.sqrt(0.95 * 0.05 / reps)), 4),
                methods=out, rows=rows)


def _cell(c: dict) -> str:
    return f"{c['seeds']} seeds, {c['tasks']} task(s), {c['episodes']} ep., {c['rate']:.0%}, SD {c['sd']}"


def markdown(result: dict) -> str:
    """The calibration table of docs/RESULTS.md's method note, from this script's JSON."""
    lo, hi = result["coverage_band"]
    n = len(result["cells"])
    out = [f"| Method | Coverage of the 95% interval: min / mean / max | Cells outside {lo:.0%}-{hi:.0%} | "
           f"Type-I error: mean / max | Cells over {result['type_I_max']:.0%} | Worst cell |",
           "|:---|---:|---:|---:|---:|:---|"]
    for name, m in result["methods"].items():
        t1 = (f"{m['type_I_mean']:.1%} / {m['type_I_max']:.1%}", f"{m['cells_type_I_over']} of {n}") \
            if "type_I_max" in m else ("—", "—")
        worst = m.get("worst_type_I_cell") if "type_I_max" in m and m["type_I_max"] > result["type_I_max"] \
            else m["worst_coverage_cell"]
        out.append(f"| {name} | {m['coverage_min']:.1%} / {m['coverage_mean']:.1%} / {m['coverage_max']:.1%} | "
                   f"{m['cells_coverage_outside_band']} of {n} | {t1[0]} | {t1[1]} | {_cell(worst)} |")
    groups = sorted({(c["seeds"], c["sd"]) for c in result["cells"]})
    out += ["", "Pooled over the cells of each (training seeds, seed SD): mean coverage / mean type-I error", "",
            "| Method | " + " | ".join(f"{s} seeds, SD {sd}" for s, sd in groups) + " |",
            "|:---|" + "---:|" * len(groups)]
    for name in result["methods"]:
        cells = []
        for g in groups:
            mine = [c[name] for c in result["cells"] if (c["seeds"], c["sd"]) == g]
            txt = f"{np.mean([c['coverage'] for c in mine]):.1%}"
            if "type_I" in mine[0]:
                txt += f" / {np.mean([c['type_I'] for c in mine]):.1%}"
            cells.append(txt)
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    reps = result["replicates"]
    noise = summarize(result["cells"], reps)["calibrated_by_noise"]
    out += ["", f"{reps} replicates per cell (Monte Carlo SE of a 95% coverage: {result['mc_se_at_95']:.1%}); an "
            f"exactly calibrated method would, by that noise alone, have ~{noise['cells_coverage_outside_band']:.0f} "
            f"cells outside the band and ~{noise['cells_type_I_over']:.0f} over the type-I limit."]
    conf = result.get("confirmation")
    if conf:
        out += ["", f"Confirmation: the {conf['cells']} cells where a method the report uses missed, simulated again "
                f"with {conf['replicates']} replicates (Monte Carlo SE {conf['mc_se_at_95']:.1%}):", "",
                "| Method | Coverage: min / max | Type-I max | Cells still outside | Where |", "|:---|---:|---:|---:|:---|"]
        for name, m in conf["methods"].items():
            where = "; ".join(f"{_cell(c)}: {c['coverage']:.1%}" + (f", type-I {c['type_I']:.1%}" if "type_I" in c
                                                                     else "") for c in m["still_outside"][:12])
            more = len(m["still_outside"]) - 12
            out.append(f"| {name} | {m['coverage_min']:.1%} / {m['coverage_max']:.1%} | "
                       f"{m['type_I_max']:.1%} | " if "type_I_max" in m else
                       f"| {name} | {m['coverage_min']:.1%} / {m['coverage_max']:.1%} | — | ")
            out[-1] += f"{len(m['still_outside'])} | {where}{f'; {more} more' if more > 0 else ''} |"
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--replicates", type=int, default=400)
    ap.add_argument("--boot", type=int, default=BOOT)
    ap.add_argument("--quick", action="store_true", help="two cells only (the default test suite's case)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--markdown", metavar="JSON", help="print the calibration table of a result file and exit")
    ap.add_argument("--confirm", metavar="JSON", help="rerun the cells where the report's methods miss, in place")
    ap.add_argument("--confirm-replicates", type=int, default=3000)
    a = ap.parse_args(argv)
    if a.markdown:
        with open(a.markdown) as f:
            print(markdown(json.load(f)), end="")
        return 0
    if a.confirm:
        with open(a.confirm) as f:
            result = json.load(f)
        t0 = time.perf_counter()
        result["confirmation"] = confirm(result, a.confirm_replicates, a.seed + 1)
        result["confirmation"].update(wall_time_s=round(time.perf_counter() - t0, 1),
                                      command="python benchmarks/inference_calibration.py " + " ".join(
                                          argv if argv is not None else sys.argv[1:]))
        print(json.dumps(result))
        with open(a.out or a.confirm, "w") as f:
            f.write(json.dumps(result, indent=1) + "\n")
        return 0
    grid = QUICK if a.quick else dict(seeds=SEEDS, episodes=EPISODES, rates=RATES, sds=SDS, tasks=TASKS)
    rng = np.random.default_rng(a.seed)
    t0 = time.perf_counter()
    rows = [run_cell(rng, a.replicates, s, t, m, p, sd, a.boot)
            for s, t, m, p, sd in itertools.product(grid["seeds"], grid["tasks"], grid["episodes"], grid["rates"],
                                                    grid["sds"])]
    result = dict(benchmark="inference_calibration", replicates=a.replicates, bootstrap_samples=a.boot,
                  seed=a.seed, beta_logit=BETA, episode_sd_logit=EPISODE_SD, alpha=ALPHA,
                  coverage_band=list(COVERAGE_BAND), type_I_max=TYPE_I_MAX,
                  grid={k: list(v) for k, v in grid.items()}, **summarize(rows, a.replicates),
                  wall_time_s=round(time.perf_counter() - t0, 1), cells=rows,
                  command="python benchmarks/inference_calibration.py " + " ".join(argv if argv is not None
                                                                                  else sys.argv[1:]))
    line = json.dumps(result, sort_keys=False)
    print(line)
    if a.out:
        with open(a.out, "w") as f:
            f.write(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
