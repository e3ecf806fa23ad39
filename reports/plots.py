"""PNG figures of a study, with deterministic bytes: Agg backend, fixed size, dpi and style, and no
``Software``/date metadata in the PNG."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.colors  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402

from tgm_reports.curves import avg_curve  # noqa: E402
from tgm_reports.study import Study  # noqa: E402
from tgm_reports.tables import SETTINGS, ordered_variants  # noqa: E402
from tgm.track.contract import BYTES, samples_metric  # noqa: E402

DPI = 100
_RC = {"figure.dpi": DPI, "savefig.dpi": DPI, "font.size": 9, "axes.grid": True, "grid.alpha": 0.3,
       "svg.hashsalt": "tgm", "path.simplify": False}


def variant_colors(study: Study) -> dict[str, str]:
    """One colour per variant for every figure of a report (tab10 in the tables' variant order)."""
    names = ordered_variants(study.variants + list(study.trains) + [e.variant for e in study.evals])
    cycle = plt.get_cmap("tab10").colors
    return {v: matplotlib.colors.to_hex(cycle[i % len(cycle)]) for i, v in enumerate(names)}


def _save(fig, path: Path) -> Path:
    fig.savefig(path, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return path


def _no_data(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what} in this study", ha="center", va="center", transform=ax.transAxes)
    ax.set_xticks([])
    ax.set_yticks([])


def training_curves(study: Study, path: Path) -> Path:
    with plt.rc_context(_RC):
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
        variants = ordered_variants(list(study.trains))
        colors = variant_colors(study)
        for v in variants:
            tr = study.trains[v]
            if tr.loss:
                a.plot(*zip(*tr.loss), label=v, lw=1.2, color=colors[v])
            curve = avg_curve(tr)
            if curve:
                b.plot(*zip(*curve), label=v, lw=1.2, marker="o", ms=3, color=colors[v])
        for ax, what, ylabel in ((a, "loss", "training loss"), (b, "train_success", "train success (%)")):
            if not ax.lines:
                _no_data(ax, what)
            else:
                ax.set_xlabel("step")
                ax.set_ylabel(ylabel)
                ax.legend(fontsize=7)
        a.set_title("Training loss per variant")
        b.set_title("Task-averaged training success")
        fig.tight_layout()
        return _save(fig, path)


def error_bar(c) -> tuple[float, float]:
    """The (low, high) end of a bar's error bar, within 0-100: the cell's 95% interval where it has one, else
    mean ± std (clipped); none (both at the mean) for a cell without either, or a missing cell (at 0)."""
    if c is None:
        return (0.0, 0.0)
    if c.ci is not None and not any(math.isnan(x) for x in c.ci):
        lo, hi = c.ci
    elif c.std is not None:
        lo, hi = c.mean - c.std, c.mean + c.std
    else:
        lo = hi = c.mean
    lo, hi = max(0.0, min(lo, c.mean)), min(100.0, max(hi, c.mean))
    return (lo, hi)


def _grouped_bars(ax, groups: list[str], series: dict[str, list], ylabel: str, colors: dict[str, str]) -> None:
    n = max(1, len(series))
    width = 0.8 / n
    for i, (name, cells) in enumerate(series.items()):
        xs = [g + (i - (n - 1) / 2) * width for g in range(len(groups))]
        means = [c.mean if c else 0.0 for c in cells]
        lows, highs = zip(*(error_bar(c) for c in cells)) if cells else ((), ())
        errs = [[m - lo for m, lo in zip(means, lows)], [hi - m for m, hi in zip(means, highs)]]
        ax.bar(xs, means, width, yerr=errs, capsize=2, label=name, error_kw={"lw": 0.8}, color=colors.get(name))
        for x, c in zip(xs, cells):
            if c is None:
                ax.text(x, 1, "—", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(groups, rotation=30, ha="right")
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, ncol=min(n, 3))


def task_bars(study: Study, path: Path) -> Path:
    evals = {e.variant: e for e in study.evals if (e.suite, e.setting, e.split) == ("rlbench", "none", "test")}
    tasks = sorted({t for e in evals.values() for t in e.tasks})
    with plt.rc_context(_RC):
        fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(tasks) + 2), 4))
        if tasks:
            series = {v: [evals[v].tasks.get(t) if v in evals else None for t in tasks]
                      for v in ordered_variants(study.variants + list(evals))}
            _grouped_bars(ax, tasks, series, "success (%)", variant_colors(study))
        else:
            _no_data(ax, "RLBench-style evaluations")
        ax.set_title("Success per task (mean, 95% interval over episodes)")
        fig.tight_layout()
        return _save(fig, path)


def setting_bars(study: Study, path: Path) -> Path:
    evals = [e for e in study.evals if e.suite == "colosseum" and e.split == "test"]
    present = {e.setting for e in evals}
    settings = [s for s in SETTINGS if s in present] + sorted(present - set(SETTINGS))
    with plt.rc_context(_RC):
        fig, ax = plt.subplots(figsize=(max(6, 1.0 * len(settings) + 2), 4))
        if settings:
            series = {}
            evaluated = {e.variant for e in study.evals}
            for v in ordered_variants(study.variants + [e.variant for e in evals]):
                if v in evaluated and v not in {e.variant for e in evals}:
                    continue                  # evaluated, just not on this suite: leave it out of the plot
                found = [study.eval(v, "colosseum", s) for s in settings]
                series[v] = [e.average() if e else None for e in found]
            _grouped_bars(ax, [SETTINGS.get(s, s) for s in settings], series, "success (%)", variant_colors(study))
        else:
            _no_data(ax, "COLOSSEUM-style evaluations")
        ax.set_title("Success per perturbation setting (task average, 95% interval)")
        fig.tight_layout()
        return _save(fig, path)


def replay_size(study: Study, path: Path) -> Path:
    strategies = sorted(study.replays)
    with plt.rc_context(_RC):
        fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
        if strategies:
            mb = [study.replays[s].metrics.get(BYTES, 0.0) / 2 ** 20 for s in strategies]
            a.bar(strategies, mb, color=["#888888", "#1f77b4"][: len(strategies)] * len(strategies))
            a.set_ylabel("replay size (MB)")
            kf = [study.replays[s].metrics.get(samples_metric("keyframe"), 0.0) for s in strategies]
            da = [study.replays[s].metrics.get(samples_metric("demo_aug"), 0.0) for s in strategies]
            b.bar(strategies, kf, label="keyframe")
            b.bar(strategies, da, bottom=kf, label="demo_aug")
            b.set_ylabel("samples")
            b.legend(fontsize=7)
        else:
            _no_data(a, "replay runs")
            _no_data(b, "replay runs")
        a.set_title("Replay buffer size")
        b.set_title("Samples per kind")
        fig.tight_layout()
        return _save(fig, path)


def plot_temporal_histograms(study: Study, path: Path) -> Path:
    strategies = [s for s in sorted(study.replays) if study.replays[s].temporal_histogram]
    with plt.rc_context(_RC):
        fig, ax = plt.subplots(figsize=(7, 3.6))
        if strategies:
            n = len(strategies)
            for i, s in enumerate(strategies):
                h = study.replays[s].temporal_histogram
                keys = sorted(h, key=lambda k: (float(k) if k.lstrip("-").replace(".", "", 1).isdigit() else 1e9, k))
                xs = [j + (i - (n - 1) / 2) * 0.8 / n for j in range(len(keys))]
                ax.bar(xs, [h[k] for k in keys], 0.8 / n, label=s)
                ax.set_xticks(range(len(keys)))
                ax.set_xticklabels(keys)
            ax.set_xlabel("keyframe position")
            ax.set_ylabel("samples")
            ax.legend(fontsize=7)
        else:
            _no_data(ax, "temporal histograms")
        ax.set_title("Samples per keyframe position")
        fig.tight_layout()
        return _save(fig, path)


ALL_PLOTS = {"training_curves.png": training_curves, "rlbench_tasks.png": task_bars,
             "colosseum_settings.png": setting_bars, "replay_size.png": replay_size,
             "temporal_histogram.png": plot_temporal_histograms}


def write_plots(study: Study, out_dir: Path) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    return {name: fn(study, out_dir / name) for name, fn in ALL_PLOTS.items()}
