"""The scaling curve of a sweep (``tgm ablate --sweep KEY=V1,V2,..``): success against the swept quantity (training
samples, steps x batch, for ``train.steps``; the value otherwise) per variant and task with 95% intervals, and the
failure causes at each point, from MLflow alone: each point is the newest finished study run of the experiment
whose sweep tags (``tgm.track.contract``) name the key and the value.

    tgm report --experiment tgm-quick-sweep --sweep train.steps --out DIR [--markdown scaling.md]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tgm.track import contract as c
from tgm_reports.failures import CAUSES, load_records, summarise
from tgm.evaluate.stats import adjust, paired_comparison
from tgm_reports.study import Cell, Study, load_study, pair_outcomes
from tgm_reports.tables import (INTERVAL_NOTE, TEST_NOTE, Block, Column, Table, fmt_p, ordered_variants, to_csv,
                                to_latex, to_markdown)

AVERAGE = "average"


@dataclass
class Point:
    """One sweep point: its study (the headline suite's cells) and its headline episode records by variant."""
    value: str
    x: float
    x_label: str
    study: Study
    records: dict[str, list[dict]]


def load_sweep(experiment: str, key: str, tracking_uri: str | None = None) -> list[Point]:
    """The sweep's points over ``key``, by x: for each value, its newest finished study run."""
    from tgm.track.mlflow_store import Tracker

    tracker = Tracker(tracking_uri, experiment, create=False)
    runs = tracker.find_runs(filter=f"tags.stage = '{c.PARENT_STAGE}' and attributes.status = 'FINISHED' and "
                                    f"tags.`{c.SWEEP_KEY_TAG}` = '{key}'")
    newest: dict[str, object] = {}
    for r in sorted(runs, key=lambda r: (r.info.start_time or 0, r.info.run_id), reverse=True):
        newest.setdefault(r.data.tags[c.SWEEP_VALUE_TAG], r)
    if not newest:
        raise LookupError(f"experiment {experiment!r} has no finished sweep point over {key!r} "
                          f"(tgm ablate --sweep {key}=V1,V2,...)")
    points = []
    for value, r in newest.items():
        rid = r.info.run_id
        points.append(Point(value, float(r.data.tags[c.SWEEP_X_TAG]), r.data.tags.get(c.SWEEP_X_LABEL_TAG, key),
                            load_study(experiment, tracking_uri, rid),
                            load_records(experiment, tracking_uri, rid, suite=c.HEADLINE_SUITE, split=c.TEST_SPLIT)))
    return sorted(points, key=lambda p: p.x)


def curve(points: list[Point]) -> dict[str, dict[str, list[tuple[float, Cell]]]]:
    """{variant: {task or "average": [(x, cell), ...]}} on the headline suite's test split."""
    out: dict[str, dict[str, list[tuple[float, Cell]]]] = {}
    for p in points:
        for v in p.study.variants:
            e = p.study.eval(v, c.HEADLINE_SUITE)
            if e is None:
                continue
            cells = {**e.tasks, AVERAGE: e.average()}
            for task, cell in cells.items():
                if cell is not None:
                    out.setdefault(v, {}).setdefault(task, []).append((p.x, cell))
    return out


def scaling_table(points: list[Point], key: str) -> Table:
    """One block per variant, one row per (point, task) and the point's average: success with its interval, the
    change from the previous point on the same episodes (``paired_comparison``; Holm over the table's tests),
    the episodes and the failure causes of the headline episodes."""
    blocks, tests = [], []
    for v in ordered_variants({v for p in points for v in p.study.variants}):
        rows, prev = [], None
        for p in points:
            e = p.study.eval(v, c.HEADLINE_SUITE)
            if e is None:
                continue
            recs = p.records.get(v, [])
            for task, cell in sorted(e.tasks.items()) + [(AVERAGE, e.average())]:
                s = summarise([r for r in recs if task in (AVERAGE, r.get("task"))])
                groups = [] if prev is None else [g for g in pair_outcomes(
                    prev, e, None if task == AVERAGE else [task]).values() if g[0]]
                r = paired_comparison(groups) if groups else None
                delta = Cell(r["diff"], ci=r["ci"]) if r else None
                if r:
                    tests.append((len(blocks), len(rows), r["pvalue"]))
                x = int(p.x) if float(p.x).is_integer() else p.x
                rows.append((f"{key}={p.value} · {task}", [x, cell, delta, fmt_p(r["pvalue"]) if r else None, None,
                                                         cell.episodes if cell else None,
                                                         *[s[k] if recs else None for k in CAUSES[:5]]]))
            prev = e
        blocks.append(Block(v, rows))
    for (b, i, _), h in zip(tests, adjust([t[2] for t in tests])):
        blocks[b].rows[i][1][4] = fmt_p(h)
    x_label = points[0].x_label if points else key
    return Table("scaling", f"Scaling over {key}", f"Success on the {c.HEADLINE_SUITE} suite's test seeds against "
                 f"{x_label}, per variant and task; failure causes of the same episodes.", "point · task",
                 [Column("x", best=None), Column("success %", best=None), Column("Δ vs previous point", best=None),
                  Column("p", best=None), Column("Holm p", best=None), Column("episodes", best=None),
                  *[Column(k, best=None) for k in CAUSES[:5]]], blocks,
                 notes=[INTERVAL_NOTE, f"x: {x_label}. Each point is its own study run (its command and commit: "
                        "the points' list below); the average is the mean over the tasks.",
                        f"Δ vs previous point: this point's success minus the previous point's, same variant, on the "
                        f"episodes both were evaluated on [95% interval]; Holm over the {len(tests)} rows with a "
                        "test (a change needs Holm p < 0.05 and its interval on one side of 0).", TEST_NOTE])


def scaling_plot(points: list[Point], key: str, path: Path) -> Path:
    """Success against x (log scale) with 95% intervals: one panel per task and the average, a line per variant."""
    import matplotlib.pyplot as plt

    from tgm_reports.plots import _RC, _save, error_bar

    data = curve(points)
    tasks = sorted({t for d in data.values() for t in d if t != AVERAGE}) + [AVERAGE]
    cycle = plt.get_cmap("tab10").colors
    with plt.rc_context(_RC):
        fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.0), sharey=True, squeeze=False)
        for ax, task in zip(axes[0], tasks):
            names = ordered_variants(data)
            for i, v in enumerate(names):
                pts = data[v].get(task, [])
                if not pts:
                    continue
                shift = 1 + 0.03 * (i - (len(names) - 1) / 2)   # side by side at each x (log scale)
                xs, ys = [x * shift for x, _ in pts], [cell.mean for _, cell in pts]
                bars = [error_bar(cell) for _, cell in pts]
                ax.errorbar(xs, ys, yerr=[[y - lo for y, (lo, _) in zip(ys, bars)],
                                          [hi - y for y, (_, hi) in zip(ys, bars)]],
                            marker="o", capsize=3, label=v, color=cycle[i % len(cycle)])
            ax.set_xscale("log")
            ax.minorticks_off()
            ticks = sorted({p.x for p in points})
            ax.set_xticks(ticks, [f"{x:,.0f}" if x >= 100 else f"{x:g}" for x in ticks])
            ax.set_ylim(0, 100)
            ax.set_title(task)
            ax.set_xlabel(points[0].x_label if points else key)
        axes[0][0].set_ylabel(f"success % ({c.HEADLINE_SUITE}, test seeds, 95% CI)")
        axes[0][-1].legend(loc="lower right", fontsize=7)
        fig.tight_layout()
        return _save(fig, path)


def write_scaling(points: list[Point], key: str, out_dir: str | Path, markdown: str = "scaling.md") -> dict[str, Path]:
    """The table (md, tex, csv), the figure and one Markdown file naming every point's study run."""
    from tgm_reports.compile import provenance_lines

    out = Path(out_dir)
    stem = Path(markdown).stem
    (out / "tables").mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    t = scaling_table(points, key)
    written = {}
    for ext, render in (("md", to_markdown), ("tex", to_latex), ("csv", to_csv)):
        p = out / "tables" / f"{stem}.{ext}"
        p.write_text(render(t), encoding="utf-8")
        written[f"tables/{stem}.{ext}"] = p
    fig = scaling_plot(points, key, out / "figures" / f"{stem}.png")
    written[f"figures/{stem}.png"] = fig
    experiment = points[0].study.experiment if points else "?"
    md = [f"# Scaling over {key} (experiment {experiment})", "",
          f"Generated from MLflow by `tgm report --experiment {experiment} --sweep {key} --out DIR"
          + ("" if markdown == "scaling.md" else f" --markdown {markdown}") + "`; each point's own command is in "
          "the list of points at the end.", "", f"![{stem}](figures/{stem}.png)", "", to_markdown(t),
          "## The points", ""]
    for p in points:
        md += [f"### {key} = {p.value} (x = {p.x:g}): study run `{p.study.parent_id}`", "",
               *provenance_lines(p.study.provenance)]
    path = out / markdown
    path.write_text("\n".join(md) + "\n", encoding="utf-8")
    written[markdown] = path
    return dict(sorted(written.items()))


def compile_scaling(experiment: str, key: str, out_dir: str | Path, tracking_uri: str | None = None,
                    markdown: str = "scaling.md") -> dict[str, Path]:
    return write_scaling(load_sweep(experiment, key, tracking_uri), key, out_dir, markdown)
