"""One row per paper claim: the paper's figure beside ours (paired on shared evaluation seeds, with its 95%
interval), the interval's half-width against the study preset's sizing target, and the verdict."""

from __future__ import annotations

import math

from tgm.config import REMEDY_VARIANTS
from tgm.evaluate.stats import paired_comparison
from tgm_reports.reference import REMEDY_CLAIMS, REMEDY_TASKS, claim_text, claims, read_reference
from tgm_reports.study import Cell, Study, cell_interval
from tgm_reports.tables import (
    MEASURED_LABEL,
    SETTINGS,
    Block,
    Column,
    Table,
    fmt_p,
    ordered_variants,
    verdict_text,
)
from tgm.sim.colors import DARK_TASKS

# the study preset's sizing targets (points): colour inversion on the dark-object tasks; every other claim
CIB_HALF_WIDTH, OTHER_HALF_WIDTH = 10.0, 12.0
PUBLISHED_NAME = {"full": "TGM-VLA", "wo_ctm": "TGM-VLA w/o CTM", "wo_itm": "TGM-VLA w/o ITM", "baseline": "RVT-2"}
CIB_PUBLISHED = {"full": "Ours", "wo_cib": "w/o CIB"}
# the dark-object tasks the colour-inversion claims pool: Table III's two and meat_off_grill (a near-black grill)
CIB_CLAIM_TASKS = (*DARK_TASKS, "meat_off_grill")


Paper = tuple[str, float] | None        # the published figures as shown, and their difference (points)


def _vs(a: float | None, b: float | None, where: str) -> Paper:
    return None if a is None or b is None else (f"{a:.1f} vs {b:.1f} ({a - b:+.1f}; {where})", a - b)


def _published_average(csv_name: str, key: str, variant: str) -> Paper:
    avg = {r["model"]: float(r["success_mean"]) for r in read_reference(csv_name) if r[key] == "AVERAGE"}
    a, b = avg.get(PUBLISHED_NAME["full"]), avg.get(PUBLISHED_NAME.get(variant, ""))
    where = "Table I average" if key == "task" else "Table II average"
    return _vs(a, b, f"{where}, {PUBLISHED_NAME.get(variant, variant)}")


def _published_cib(variant: str, split: str) -> Paper:
    rows = [r for r in read_reference("color_inversion_published.csv") if r["split"] == split]

    def mean(name: str) -> float | None:
        xs = [float(r["success_mean"]) for r in rows if r["variant"] == name]
        return sum(xs) / len(xs) if xs else None

    if variant not in CIB_PUBLISHED:
        return None
    tasks = sorted({r["task"] for r in rows})
    return _vs(mean(CIB_PUBLISHED["full"]), mean(CIB_PUBLISHED[variant]),
               f"Table III {split}, mean of {', '.join(tasks)}")


def claim_specs(study: Study) -> list[dict]:
    """Every claim the study has data for: label, variant, suite, settings, split, tasks, the paper's figures
    (``Paper``) and the half-width target."""
    evaluated = {e.variant for e in study.evals}
    variants = [v for v in ordered_variants(study.variants + list(evaluated)) if v != "full"]
    colosseum = tuple(s for s in SETTINGS if s != "none" and study.eval("full", "colosseum", s) is not None)
    specs = []
    for v in (v for v in variants if v not in REMEDY_VARIANTS):
        specs.append(dict(label=f"Table I: full > {v} (every task)", variant=v, suite="rlbench", settings="none",
                          split="test", tasks=None, paper=_published_average("rlbench_published.csv", "task", v),
                          target=OTHER_HALF_WIDTH))
        if colosseum:
            specs.append(dict(label=f"Table II: full > {v} ({', '.join(SETTINGS[s] for s in colosseum)})",
                              variant=v, suite="colosseum", settings=colosseum, split="test", tasks=None,
                              paper=_published_average("colosseum_published.csv", "setting", v),
                              target=OTHER_HALF_WIDTH))
    for v in (v for v in ("wo_cib", "depth_branch") if v in variants):
        for split in ("test", "train"):
            e = study.eval("full", "rlbench", "none", split)
            tasks = [t for t in CIB_CLAIM_TASKS if e is not None and t in e.tasks]
            where = ", ".join(tasks) or "dark-object tasks"
            specs.append(dict(label=f"Table III: full > {v} ({split} seeds; {where})", variant=v,
                              suite="rlbench", settings="none", split=split, tasks=set(tasks),
                              paper=_published_cib(v, split),
                              target=CIB_HALF_WIDTH if (v, split) == ("wo_cib", "test") else OTHER_HALF_WIDTH))
    for v in (v for v in variants if v in REMEDY_VARIANTS):
        rem = v.removeprefix("wo_")
        task = REMEDY_TASKS.get(rem)
        own = bool(study.paired(v, "rlbench", tasks={task}))
        c = claims().get(REMEDY_CLAIMS.get(rem, ""))
        specs.append(dict(label=f"Sec. III-A: {rem} helps ({task if own else 'every task; ' + task + ' not run'})",
                          variant=v, suite="rlbench", settings="none", split="test",
                          tasks={task} if own else None,
                          paper=(claim_text(c), float(c["tgm_vla"]) - float(c["baseline"])) if c else None,
                          target=OTHER_HALF_WIDTH))
    return specs


def _paper_inside(paper: Paper, lo: float, hi: float) -> str | None:
    """Where the paper's difference lies against our interval of the same difference."""
    if paper is None:
        return None
    d = paper[1]
    return "inside" if lo <= d <= hi else (f"above: ours is smaller by at least {d - hi:.1f}" if d > hi
                                           else f"below: ours is larger by at least {lo - d:.1f}")


def claim_row(study: Study, spec: dict) -> list:
    paper = spec["paper"]
    pairs = study.paired(spec["variant"], spec["suite"], spec["settings"], spec["split"], tasks=spec["tasks"])
    if not pairs:
        return [paper[0] if paper else None] + [None] * 8
    r = paired_comparison(pairs)
    xs = tuple(tuple(x) for x, _ in pairs)
    ys = tuple(tuple(y) for _, y in pairs)
    lo, hi = 0.0 - r["ci"][1], 0.0 - r["ci"][0]          # full - variant; 0.0 - x: never "-0.0"
    half = (hi - lo) / 2
    # an interval shrinks as 1 / sqrt(pairs): the pairs the target takes at the spread this one has
    met = ("met" if half <= spec["target"] + 1e-9
           else f"not met: ~{math.ceil(r['n'] * (half / spec['target']) ** 2):,} pairs")
    return [paper[0] if paper else None, r["n"], Cell(r["x_rate"], ci=cell_interval(xs)),
            Cell(r["y_rate"], ci=cell_interval(ys)), Cell(0.0 - r["diff"], ci=(lo, hi)),
            f"±{half:.1f} (target ±{spec['target']:.0f}: {met})", _paper_inside(paper, lo, hi),
            fmt_p(r["pvalue"]), verdict_text(r)]


def table_claims(study: Study, remedies_only: bool = False) -> Table:
    """Every claim the study measured; ``remedies_only``: the remedy pairs of Sec. III-A alone."""
    cols = [Column("Paper: full vs variant (Δ)", None), Column("Pairs", None), Column("full %", None),
            Column("Variant %", None), Column("Δ full − variant [95% CI]", None),
            Column("CI half-width", None), Column("Paper's Δ vs our interval", None), Column("McNemar exact p", None),
            Column("Verdict", None)]
    specs = [s for s in claim_specs(study) if not remedies_only or s["variant"] in REMEDY_VARIANTS]
    rows = [(s["label"], claim_row(study, s)) for s in specs]
    return Table("remedy_claims" if remedies_only else "claims",
                 "The remedy pairs of Sec. III-A" if remedies_only else "The paper's claims on our suite",
                 "Each claim of the paper that this study measured: the paper's figures (RLBench/CoppeliaSim, "
                 "published), ours paired on the episodes both variants were evaluated on (training seed, task, "
                 "setting, evaluation seed), the half-width of our 95% interval against the study's sizing "
                 "target, and the verdict, decided by the interval and the exact McNemar test, never the point "
                 "estimate.", "Claim", cols, [Block(MEASURED_LABEL + "; first column published", rows)],
                 notes=[("Sizing: the interval (a bootstrap over training seeds, then pairs) shrinks as 1/sqrt(n); "
                         "where a target is not met, n·(half-width / target)² pairs would meet it at this spread."),
                        ("Paper's Δ vs our interval: inside = our data cannot tell the paper's effect from ours; "
                         "above = an effect as large as the paper's is excluded on our suite (a claim that does not "
                         "reproduce in size, whatever the verdict on its direction)."),
                        ("Paper figures are the published means (the baseline's: RVT-2, our baseline's recipe); "
                         "Table III's published tasks are stack_cups and setup_chess; ours pool every dark-object "
                         "task the study evaluated on that split (stack_cups, setup_chess, meat_off_grill)."),
                        "Verdicts: see paired_vs_full; inconclusive rows give the pairs a McNemar test would need."])
