"""The paper's tables, compiled from a ``Study`` (MLflow alone), in Markdown, LaTeX (booktabs) and CSV.

Tables: table1_rlbench (Table I), table2_colosseum (Table II), table3_color_inversion (Table III), cleaning_remedies,
diagnosis; the sampling tables are in ``tgm_reports.sampling``, the one-row-per-claim table and paired_vs_full in
``tgm_reports.claims``. Published rows (``reference``) are a separate block labelled "published
(RLBench/CoppeliaSim)" and never mix with ours. The run and metric names the study was read from are in
``tgm.track.contract``.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field

from tgm.config import VARIANTS
from tgm.data.cleaning import REMEDIES
from tgm.evaluate.stats import paired_comparison
from tgm_reports.reference import (
    REMEDY_CLAIMS,
    REMEDY_TASKS,
    claim_text,
    claims,
    models_in_order,
    published_cell,
    read_reference,
)
from tgm_reports.study import REPEATS_SPREAD, SEEDS_SPREAD, Cell, Study, average_cells, cell_interval
from tgm.track.contract import cleaning_metric, parse_cleaning_metric

MISSING = "—"
INTERVAL_NOTE = ("[a, b]: 95% interval of the success rate over the cell's episodes (Wilson; with several training "
                 "seeds Wilson at the effective size n / deff, deff from the between-seed variance, with "
                 "Korn-Graubard's t(seeds - 1) factor; calibrated by simulation, docs/results/inference_calibration.json: "
                 "conservative without seed variance and somewhat below 95% at three seeds with large seed "
                 "variance, as docs/RESULTS.md's method note says).")
TEST_NOTE = ("Test: with two or more training seeds the seed is the unit: the paired t test on the per-seed mean "
             "differences, t with seeds - 1 df (a GEE clustered by training seed with the Kauermann-Carroll "
             "sandwich; where every seed's mean difference is the same, the episodes' own error); the interval is "
             "the same t interval. "
             "With one training seed, the exact McNemar test and a t interval over the pairs: conditional on that "
             "one policy, they say nothing about another training seed. Calibration by simulation: "
             "docs/results/inference_calibration.json (benchmarks/inference_calibration.py).")
PUBLISHED_SPREAD = "published ± is over evaluation repeats of one policy"
PUBLISHED_LABEL = "published (RLBench/CoppeliaSim)"
MEASURED_LABEL = "measured (this project, PyBullet suite)"
VARIANT_ORDER = VARIANTS
CIB_VARIANTS = ("full", "wo_cib", "depth_branch")   # Table III's rows: colour inversion vs none vs depth branch
# COLOSSEUM settings in the paper's column order; ``none`` is the unperturbed "RLBench" column.
SETTINGS = {
    "all_factors": "All Perturbations", "mo_color": "MO-COLOR", "ro_color": "RO-COLOR",
    "mo_texture": "MO-TEXTURE", "ro_texture": "RO-TEXTURE", "mo_size": "MO-SIZE", "ro_size": "RO-SIZE",
    "light_color": "Light Color", "table_color": "Table Color", "table_texture": "Table Texture",
    "distractor": "Distractor", "background_texture": "Background Texture", "none": "RLBench",
    "camera_pose": "Camera Pose",
}


# ------------------------------------------------------------------------------------------ table model
@dataclass
class Column:
    name: str
    best: str | None = "max"        # "max", "min" or None (not ranked, never bold)
    group: str | None = None        # a spanning header over consecutive columns (LaTeX \cmidrule, Markdown prefix)


@dataclass
class Block:
    label: str
    rows: list[tuple[str, list]]     # (row label, cells: Cell | float | int | str | None)


@dataclass
class Table:
    key: str
    title: str
    caption: str
    row_header: str
    columns: list[Column]
    blocks: list[Block] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def bold_mask(self, block: Block) -> list[list[bool]]:
        """Best in each rankable column within one block (ties all bold; published blocks ranked apart)."""
        mask = [[False] * len(self.columns) for _ in block.rows]
        for j, col in enumerate(self.columns):
            if col.best is None:
                continue
            vals = [(i, _value(cells[j])) for i, (_, cells) in enumerate(block.rows)]
            vals = [(i, v) for i, v in vals if v is not None]
            if len(vals) < 2:
                continue
            target = max(v for _, v in vals) if col.best == "max" else min(v for _, v in vals)
            for i, v in vals:
                if abs(v - target) < 1e-9:
                    mask[i][j] = True
        return mask


@dataclass(frozen=True)
class Stat:
    """A number shown as ``text`` (e.g. a p-value as "<0.001"); the CSV keeps the number."""
    value: float
    text: str


def _value(c) -> float | None:
    if isinstance(c, Cell):
        return c.mean
    if isinstance(c, Stat):
        return c.value
    if isinstance(c, (int, float)) and not isinstance(c, bool):
        return float(c)
    return None


def _has_ci(c: Cell) -> bool:
    return c.ci is not None and not any(math.isnan(x) for x in c.ci)


def spread_text(blocks: list[Block]) -> str:
    """What the ± of the measured cells is over: "± std over training seeds", "over evaluation repeats" (one
    training seed), both, or none at all."""
    spreads = {c.spread for b in blocks if b.label.startswith(MEASURED_LABEL) for _, cells in b.rows
               for c in cells if isinstance(c, Cell) and c.std is not None}
    names = {SEEDS_SPREAD: "training seeds (each seed's mean)", REPEATS_SPREAD: "evaluation repeats of one policy"}
    said = [names.get(x, str(x)) for x in (SEEDS_SPREAD, REPEATS_SPREAD, *sorted(spreads - set(names), key=str))
            if x in spreads]
    if not said:
        return "mean (no ± : one value per cell)"
    return "mean ± std over " + " or ".join(said)


def fmt(c, latex: bool = False) -> str:
    """A cell as shown: ``62.5 ± 17.7 [40.1, 80.2]`` (mean ± std, then the 95% interval); no ± without a std."""
    if c is None:
        return "--" if latex else MISSING
    if isinstance(c, Stat):
        return _latex_escape(c.text) if latex else c.text
    if isinstance(c, Cell):
        txt = f"{c.mean:.1f}"
        if c.std is not None:
            txt += f" $\\pm$ {c.std:.1f}" if latex else f" ± {c.std:.1f}"
        if _has_ci(c):
            txt += f" [{c.ci[0]:.1f}, {c.ci[1]:.1f}]"
        return txt
    if isinstance(c, float):
        return f"{c:.2f}" if abs(c) < 10 else f"{c:.1f}"
    if isinstance(c, int):
        return f"{c:,}".replace(",", "{,}") if latex else f"{c:,}"
    return _latex_escape(str(c)) if latex else str(c)


def _latex_escape(s: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                 ("$", r"\$"), ("—", "--"), ("±", r"$\pm$"), ("→", r"$\rightarrow$"), ("Δ", r"$\Delta$"),
                 ("−", "-"), ("~", r"$\sim$"), ("<", r"$<$"), (">", r"$>$"), ("×", r"$\times$"), ("≥", r"$\geq$")):
        s = s.replace(a, b)
    return s


def _col_headers(t: Table) -> list[str]:
    return [f"{c.group} {c.name}" if c.group else c.name for c in t.columns]


def to_markdown(t: Table) -> str:
    out = [f"### {t.title}", "", t.caption, ""]
    for block in t.blocks:
        out += [f"**{block.label}**", ""]
        out.append("| " + " | ".join([t.row_header] + _col_headers(t)) + " |")
        out.append("|" + "|".join([":---"] + ["---:"] * len(t.columns)) + "|")
        for (label, cells), bold in zip(block.rows, t.bold_mask(block)):
            txt = [f"**{fmt(c)}**" if b else fmt(c) for c, b in zip(cells, bold)]
            out.append("| " + " | ".join([label] + txt) + " |")
        out.append("")
    out += [f"- {n}" for n in t.notes]
    return "\n".join(out).rstrip() + "\n"


def to_latex(t: Table) -> str:
    ncol = len(t.columns) + 1
    lines = [r"\begin{table*}[t]", r"\centering", r"\small", f"\\caption{{{_latex_escape(t.caption)}}}",
             f"\\label{{tab:{t.key}}}", r"\resizebox{\textwidth}{!}{%",
             r"\begin{tabular}{l" + "c" * len(t.columns) + "}", r"\toprule"]
    if any(c.group for c in t.columns):
        top, rules, j = [""], [], 0
        while j < len(t.columns):
            g, k = t.columns[j].group, j
            while k < len(t.columns) and t.columns[k].group == g:
                k += 1
            top.append(f"\\multicolumn{{{k - j}}}{{c}}{{{_latex_escape(g)}}}" if g else "")
            if g:
                rules.append(f"\\cmidrule(lr){{{j + 2}-{k + 1}}}")
            else:
                top += [""] * (k - j - 1)
            j = k
        lines.append(" & ".join(top) + r" \\")
        lines.append(" ".join(rules))
    lines.append(" & ".join([_latex_escape(t.row_header)] + [_latex_escape(c.name) for c in t.columns]) + r" \\")
    lines.append(r"\midrule")
    for bi, block in enumerate(t.blocks):
        if bi:
            lines.append(r"\midrule")
        lines.append(f"\\multicolumn{{{ncol}}}{{l}}{{\\textit{{{_latex_escape(block.label)}}}}} \\\\")
        for (label, cells), bold in zip(block.rows, t.bold_mask(block)):
            txt = [f"\\textbf{{{fmt(c, True)}}}" if b else fmt(c, True) for c, b in zip(cells, bold)]
            lines.append(" & ".join([_latex_escape(label)] + txt) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}}"]
    if t.notes:
        lines.append(r"\par\smallskip\footnotesize " + " ".join(_latex_escape(n) for n in t.notes))
    lines.append(r"\end{table*}")
    return "\n".join(lines) + "\n"


def to_csv(t: Table) -> str:
    """Long format: one line per cell, with ``source`` (measured or published), the bold flag and the shown text."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["table", "source", "row", "column", "mean", "std", "ci_low", "ci_high", "n_episodes", "n", "best",
                "text"])
    for block in t.blocks:
        for (label, cells), bold in zip(block.rows, t.bold_mask(block)):
            for col, c, b in zip(_col_headers(t), cells, bold):
                lo = hi = ne = ""
                if isinstance(c, Cell):
                    mean, std, n = f"{c.mean:.4f}", "" if c.std is None else f"{c.std:.4f}", c.n
                    if _has_ci(c):
                        lo, hi = f"{c.ci[0]:.4f}", f"{c.ci[1]:.4f}"
                    ne = "" if c.episodes is None else c.episodes
                elif isinstance(c, Stat):
                    mean, std, n = f"{c.value:.6g}", "", ""
                elif _value(c) is not None:
                    mean, std, n = f"{_value(c):.4f}", "", ""
                else:
                    mean, std, n = "", "", ""
                w.writerow([t.key, block.label, label, col, mean, std, lo, hi, ne, n, int(b), fmt(c)])
    return buf.getvalue()


# ------------------------------------------------------------------------------------------ helpers
def ordered_variants(names) -> list[str]:
    names = list(dict.fromkeys(names))
    return [v for v in VARIANT_ORDER if v in names] + sorted(v for v in names if v not in VARIANT_ORDER)


def fmt_duration(s: float | None) -> str | None:
    if s is None:
        return None
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def fmt_bytes(b: float | None) -> str | None:
    if b is None:
        return None
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):          # decimal units
        if b >= scale:
            return f"{b / scale:.2f} {unit}"
    return f"{b:.0f} B"


def _rank(values: dict[str, float | None]) -> dict[str, float]:
    """Rank 1 = best (highest); ties share the average rank; missing values are not ranked."""
    have = sorted(((v, k) for k, v in values.items() if v is not None), key=lambda x: -x[0])
    ranks: dict[str, float] = {}
    i = 0
    while i < len(have):
        j = i
        while j + 1 < len(have) and abs(have[j + 1][0] - have[i][0]) < 1e-9:
            j += 1
        for k in range(i, j + 1):
            ranks[have[k][1]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


# ------------------------------------------------------------------------------------------ Table I
def paper_task_order(tasks, pub: list[dict]) -> list[str]:
    """``tasks`` in the column order of the paper's Table I (its published rows), then any others by name."""
    order = {t: i for i, t in enumerate(dict.fromkeys(r["task"] for r in pub if r["task"] != "AVERAGE"))}
    return sorted(set(tasks), key=lambda t: (order.get(t, len(order)), t))


def table1_rlbench(study: Study) -> Table:
    evals = {e.variant: e for e in study.evals if (e.suite, e.setting, e.split) == ("rlbench", "none", "test")}
    pub = read_reference("rlbench_published.csv")
    tasks = paper_task_order({t for e in evals.values() for t in e.tasks}, pub)
    cols = [Column("Avg. success"), Column("Training hardware", None), Column("Wall time", None)]
    cols += [Column(t) for t in tasks]
    rows = []
    for v in ordered_variants(study.variants + list(evals)):
        e, tr = evals.get(v), study.trains.get(v)
        cells = [e.tasks.get(t) if e else None for t in tasks]
        rows.append((v, [average_cells(cells) if tasks else None, tr.hardware if tr else None,
                         fmt_duration(tr.wall_time_s) if tr else None] + cells))
    hw = {r["model"]: r["reported_hardware"] for r in read_reference("training_hardware_published.csv")}
    prow = []
    for model in models_in_order(pub):
        by_task = {r["task"]: published_cell(r) for r in pub if r["model"] == model}
        h = hw.get(model)
        prow.append((model, [by_task.get("AVERAGE"), None if h in (None, "-") else h, None]
                     + [by_task.get(t) for t in tasks]))
    blocks = [Block(MEASURED_LABEL, rows), Block(PUBLISHED_LABEL, prow)]
    return Table("table1_rlbench", "Table I: multi-task success on the RLBench-style suite",
                 f"Success rate (%) per task, {spread_text(blocks)} [95% interval over the episodes]; "
                 "best of each block (by the mean) in bold. "
                 "Published rows were measured on RLBench in CoppeliaSim, ours on this project's PyBullet "
                 "suite: compare within a block, not across.",
                 "Model", cols, blocks,
                 notes=["Published Avg. success is the paper's average over its 18 RLBench tasks; "
                        f"{PUBLISHED_SPREAD}.", INTERVAL_NOTE, f"{MISSING}: no finished run (failed or not run)."])


# ------------------------------------------------------------------------------------------ Table II
def table2_colosseum(study: Study) -> Table:
    evals = [e for e in study.evals if e.suite == "colosseum" and e.split == "test"]
    present = {e.setting for e in evals}
    if evals and any(e.suite == "rlbench" and e.setting == "none" for e in study.evals):
        present.add("none")   # the RLBench column (see Study.eval)
    settings = [s for s in SETTINGS if s in present] + sorted(present - set(SETTINGS))
    variants = ordered_variants(study.variants + [e.variant for e in evals])
    grid = {v: {s: (study.eval(v, "colosseum", s).average() if study.eval(v, "colosseum", s) else None)
                for s in settings} for v in variants}
    ranks = {s: _rank({v: (grid[v][s].mean if grid[v][s] else None) for v in variants}) for s in settings}
    cols = [Column("Average"), Column("Avg. rank", "min")] + [Column(SETTINGS.get(s, s)) for s in settings]
    rows = []
    for v in variants:
        cells = [grid[v][s] for s in settings]
        avg = average_cells(cells) if cells else None
        rk = [ranks[s][v] for s in settings if v in ranks[s]]
        rows.append((v, [avg, sum(rk) / len(rk) if rk and len(rk) == len(settings) else None] + cells))
    pub = read_reference("colosseum_published.csv")
    prow = []
    for model in models_in_order(pub):
        d = {r["setting"]: published_cell(r) for r in pub if r["model"] == model}
        rank = d.get("AVG_RANK")
        prow.append((model, [d.get("AVERAGE"), rank.mean if rank else None]
                     + [d.get(SETTINGS.get(s, s)) for s in settings]))
    blocks = [Block(MEASURED_LABEL, rows), Block(PUBLISHED_LABEL, prow)]
    return Table("table2_colosseum", "Table II: generalisation under COLOSSEUM-style perturbations",
                 f"Success rate (%) per perturbation setting (task average, {spread_text(blocks)} [95% interval "
                 "over the episodes]), their average and the average rank across settings (lower is better; ranked "
                 "by the mean); best of each block in bold.",
                 "Model", cols, blocks,
                 notes=["RLBench column = the unperturbed setting (none).",
                        "Published Average and Avg. rank are the paper's, over its 14 settings and 6 models "
                        f"(ours: over the settings measured); {PUBLISHED_SPREAD}.",
                        INTERVAL_NOTE, f"{MISSING}: no finished run."])


# ------------------------------------------------------------------------------------------ Table III
def table3_tasks() -> tuple[str, ...]:
    """Table III's tasks: the paper's (its published file), in its order."""
    return tuple(dict.fromkeys(r["task"] for r in read_reference("color_inversion_published.csv")))


def table3_color_inversion(study: Study) -> Table:
    tasks = table3_tasks()
    cols = [Column(t, group=split.capitalize()) for split in ("train", "test") for t in tasks]
    rows = []
    for v in ordered_variants(list(CIB_VARIANTS)):
        cells = []
        for split in ("train", "test"):
            e = study.eval(v, "rlbench", "none", split)
            cells += [e.tasks.get(t) if e else None for t in tasks]
        rows.append((v, cells))
    pub = read_reference("color_inversion_published.csv")
    prow = []
    for model in models_in_order(pub, "variant"):
        d = {(r["split"], r["task"]): published_cell(r) for r in pub if r["variant"] == model}
        prow.append((model, [d.get((s, t)) for s in ("train", "test") for t in tasks]))
    blocks = [Block(MEASURED_LABEL, rows), Block(PUBLISHED_LABEL, prow)]
    return Table("table3_color_inversion", "Table III: colour inversion branch on dark-object tasks",
                 "Success rate (%) on training seeds (Train) and held-out seeds (Test): full model (colour "
                 f"inversion branch) vs without it (wo_cib) vs a depth branch in its place; {spread_text(blocks)}.",
                 "Variant", cols, blocks,
                 notes=["Published: 'Ours' = TGM-VLA, 'w/o CIB' = without the colour inversion branch; "
                        f"{PUBLISHED_SPREAD}.", INTERVAL_NOTE])


def _int(v: float | None) -> int | None:
    return None if v is None else int(round(v))


# ------------------------------------------------------------------------------------------ cleaning
def cleaning_remedies(study: Study) -> Table:
    found = {p[0] for r in study.replays.values() for k in r.metrics if (p := parse_cleaning_metric(k))}
    remedies = list(REMEDIES) + sorted(found - set(REMEDIES))
    cols = [Column("Changed (conventional)", None), Column("Changed (optimized)", None),
            Column("Other counts (optimized)", None), Column("Measured Δ success (full − wo_remedy)", None),
            Column("Published effect", None)]
    full = study.eval("full", "rlbench", "none", "test")
    full_avg = full.average() if full else None
    published = claims()
    rows = []
    for rem in remedies:
        cells = []
        for s in ("conventional", "optimized"):
            r = study.replays.get(s)
            cells.append(_int(r.metrics.get(cleaning_metric(rem))) if r else None)
        opt = study.replays.get("optimized")
        other = []
        if opt:
            for k, v in opt.metrics.items():
                p = parse_cleaning_metric(k)
                if p and p[0] == rem and p[1] != "num_changed":
                    other.append(f"{p[1]}={v:g}")
        cells.append(", ".join(other) or None)
        wo = study.eval(f"wo_{rem}", "rlbench", "none", "test")
        wo_avg = wo.average() if wo else None
        target = REMEDY_TASKS.get(rem)
        pairs = study.paired(f"wo_{rem}", "rlbench", tasks={target})
        where = f"on {target}"
        if not pairs:      # the remedy's own task not in the study: every shared task
            pairs, where = study.paired(f"wo_{rem}", "rlbench"), f"all tasks ({target} not evaluated)"
        if pairs:          # full - wo_<remedy> on the shared episodes, its interval and p (verdict: claims)
            r = paired_comparison(pairs)
            d, lo, hi = (0.0 - x for x in (r["diff"], r["ci"][1], r["ci"][0]))   # 0.0 - x: never "-0.0"
            cells.append(f"{d:+.1f} pts [{lo:.1f}, {hi:.1f}] {where}, p = {fmt_p(r['pvalue']).text}")
        else:
            cells.append(f"{full_avg.mean - wo_avg.mean:+.1f} pts" if full_avg and wo_avg else None)
        c = published.get(REMEDY_CLAIMS.get(rem, ""))
        cells.append(claim_text(c) if c else None)
        rows.append((rem, cells))
    return Table("cleaning_remedies", "Data cleaning remedies and their effect",
                 "What each cleaning remedy changed in the replay buffers (our counts), the measured success change "
                 "when it is switched off (where a wo_<remedy> variant was evaluated), and the paper's reported "
                 "effect (published, RLBench/CoppeliaSim).",
                 "Remedy", cols, [Block(MEASURED_LABEL + "; last column published (RLBench/CoppeliaSim)", rows)],
                 notes=[("Measured Δ: full − wo_<remedy> on their shared episodes of the remedy's own task where the "
                         "study evaluated it, else of every task (RLBench-style suite), its 95% interval and "
                         "its p (unadjusted; the verdict on the claim that the remedy helps, adjusted over its "
                         "family, is in the claims table)."), TEST_NOTE])


# ------------------------------------------------------------------------------------------ paired vs full
def fmt_p(p: float) -> Stat | None:
    if p is None or math.isnan(p):
        return None
    return Stat(p, "<0.001" if p < 0.001 else f"{p:.3f}")


# ------------------------------------------------------------------------------------------ diagnosis
def _scenario(v: str) -> str:
    return f"Scenario {v}" if v in ("A", "B", "C") else v


def table_diagnosis(study: Study) -> Table:
    trains = sorted(study.train_runs.items())
    tasks = sorted({t for _, tr in trains for t in tr.diagnosis})
    rows = []
    for v in ordered_variants(study.variants + [k[0] for k, _ in trains]):
        by_seed = {seed: tr.diagnosis for (var, seed), tr in trains if var == v}
        cells = []
        for t in tasks:
            got = {seed: d[t] for seed, d in by_seed.items() if t in d}
            if not got:
                cells.append(None)
            elif len(set(got.values())) == 1:
                cells.append(_scenario(next(iter(got.values()))))
            else:
                cells.append(", ".join(f"{_scenario(d)} (seed {seed})" for seed, d in sorted(got.items())))
        rows.append((v, cells))
    return Table("diagnosis", "Training diagnosis per task (Sec. III-A)",
                 "The Scenario each variant's training success curve shows per task: A = erroneous samples "
                 "(persistent decline; clean the data), B = ineffective keyframes (variations stuck at zero), "
                 "C = generalisation gap (train high, test lower), healthy = none of these.",
                 "Variant", [Column(t, None) for t in tasks], [Block(MEASURED_LABEL, rows)],
                 notes=[("Read from the training runs' diagnosis/<task> tags; where training seeds disagree, each "
                         "seed's scenario is listed."), f"{MISSING}: no finished training run or no diagnosis."])
