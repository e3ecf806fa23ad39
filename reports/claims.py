"""One row per paper claim: the paper's figure (on the tasks and settings we measured) beside ours (paired on
shared evaluation seeds, with its 95% interval), the test clustered by training seed and its Holm-adjusted p over
the table's family, whether an effect as large as the paper's is excluded, the design that would detect it, and
the verdict."""

from __future__ import annotations

from typing import NamedTuple

from tgm.config import REMEDY_VARIANTS
from tgm.evaluate.stats import ALPHA, adjust, claim_verdict, detection_design, one_sided_bound, paired_comparison
from tgm_reports.reference import REMEDY_CLAIMS, REMEDY_TASKS, claim_text, claims, read_reference
from tgm_reports.study import Cell, Study, cell_interval
from tgm_reports.tables import (
    MEASURED_LABEL,
    MISSING,
    SETTINGS,
    TEST_NOTE,
    Block,
    Column,
    Table,
    fmt_p,
    ordered_variants,
    table3_tasks,
)

PUBLISHED_NAME = {"full": "TGM-VLA", "wo_ctm": "TGM-VLA w/o CTM", "wo_itm": "TGM-VLA w/o ITM", "baseline": "RVT-2"}
CIB_PUBLISHED = {"full": "Ours", "wo_cib": "w/o CIB"}
# the colour-inversion claims pool the study's dark-object tasks (its demos run's task tags) and meat_off_grill
# (a near-black grill)
CIB_EXTRA_TASKS = ("meat_off_grill",)


class Paper(NamedTuple):
    """The published figures as shown, their difference (points) and what our row pools beyond them."""
    text: str
    delta: float
    ours_more: tuple[str, ...] = ()


def _vs(a: float | None, b: float | None, where: str, ours_more=()) -> Paper | None:
    return None if a is None or b is None else Paper(f"{a:.1f} vs {b:.1f} ({a - b:+.1f}; {where})", a - b,
                                                     tuple(ours_more))


def _restricted(rows: list[dict], key: str, model_key: str, a: str, b: str, ours: list[str]):
    """The paper's means of models ``a`` and ``b`` over the entries of ``ours`` it published (both models),
    those entries, and ours beyond them."""
    val = {(r[model_key], r[key]): float(r["success_mean"]) for r in rows}
    both = [k for k in ours if (a, k) in val and (b, k) in val]
    if not both:
        return None, None, [], list(ours)
    return (sum(val[(a, k)] for k in both) / len(both), sum(val[(b, k)] for k in both) / len(both), both,
            [k for k in ours if k not in both])


def _published(csv_name: str, key: str, variant: str, ours: list[str]) -> Paper | None:
    """Table I (``key`` task) or II (setting): the paper's full vs the variant's published model on the tasks or
    settings we measured; the paper's own average where it published none of ours."""
    rows, a, b = read_reference(csv_name), PUBLISHED_NAME["full"], PUBLISHED_NAME.get(variant, "")
    table = "Table I" if key == "task" else "Table II"
    ma, mb, both, more = _restricted(rows, key, "model", a, b, ours)
    if not both:
        avg = {r["model"]: float(r["success_mean"]) for r in rows if r[key] == "AVERAGE"}
        return _vs(avg.get(a), avg.get(b), f"{table} average, {b or variant}; none of our {key}s published")
    return _vs(ma, mb, f"{table}, {b}, mean of {', '.join(both)}", more)


def _published_cib(variant: str, split: str, ours: list[str]) -> Paper | None:
    if variant not in CIB_PUBLISHED:
        return None
    rows = [r for r in read_reference("color_inversion_published.csv") if r["split"] == split]
    ma, mb, both, more = _restricted(rows, "task", "variant", CIB_PUBLISHED["full"], CIB_PUBLISHED[variant], ours)
    return _vs(ma, mb, f"Table III {split}, mean of {', '.join(both)}", more) if both else None


def claim_specs(study: Study) -> list[dict]:
    """Every claim the study has data for: label, variant, suite, settings, split, tasks and the paper's figures
    (``Paper``, on the tasks or settings we measured)."""
    evaluated = {e.variant for e in study.evals}
    variants = [v for v in ordered_variants(study.variants + list(evaluated)) if v != "full"]
    colosseum = tuple(s for s in SETTINGS if s != "none" and study.eval("full", "colosseum", s) is not None)
    full = study.eval("full", "rlbench", "none", "test")
    our_tasks = sorted(full.tasks) if full is not None else []
    specs = []
    for v in (v for v in variants if v not in REMEDY_VARIANTS):
        specs.append(dict(label=f"Table I: full > {v} (every task)", variant=v, suite="rlbench", settings="none",
                          split="test", tasks=None, paper=_published("rlbench_published.csv", "task", v, our_tasks)))
        if colosseum:
            specs.append(dict(label=f"Table II: full > {v} ({', '.join(SETTINGS[s] for s in colosseum)})",
                              variant=v, suite="colosseum", settings=colosseum, split="test", tasks=None,
                              paper=_published("colosseum_published.csv", "setting", v,
                                               [SETTINGS[s] for s in colosseum])))
    tagged = study.tasks_tagged("dark_objects")
    cib_tasks = [*(t for t in table3_tasks() if t in tagged), *sorted(set(tagged) - set(table3_tasks())),
                 *CIB_EXTRA_TASKS]
    for v in (v for v in ("wo_cib", "depth_branch") if v in variants):
        for split in ("test", "train"):
            e = study.eval("full", "rlbench", "none", split)
            tasks = [t for t in cib_tasks if e is not None and t in e.tasks]
            where = ", ".join(tasks) or "dark-object tasks"
            specs.append(dict(label=f"Table III: full > {v} ({split} seeds; {where})", variant=v,
                              suite="rlbench", settings="none", split=split, tasks=set(tasks),
                              paper=_published_cib(v, split, tasks)))
    for v in (v for v in variants if v in REMEDY_VARIANTS):
        rem = v.removeprefix("wo_")
        task = REMEDY_TASKS.get(rem)
        own = bool(study.paired(v, "rlbench", tasks={task}))
        c = claims().get(REMEDY_CLAIMS.get(rem, ""))
        specs.append(dict(label=f"Sec. III-A: {rem} helps ({task if own else 'every task; ' + task + ' not run'})",
                          variant=v, suite="rlbench", settings="none", split="test",
                          tasks={task} if own else None,
                          paper=Paper(claim_text(c), float(c["tgm_vla"]) - float(c["baseline"])) if c else None))
    return specs


def equivalence_text(paper: Paper | None, r: dict) -> str | None:
    """The one-sided 95% test of "the effect is as large as the paper's" (the equivalence half of a TOST) on
    full - variant, said plainly."""
    if paper is None or paper.delta == 0 or not r["n"]:
        return None
    d = paper.delta
    bound = 0.0 - one_sided_bound(r, upper=False) if d > 0 else 0.0 - one_sided_bound(r, upper=True)
    side = "upper" if d > 0 else "lower"
    excluded = bound < d if d > 0 else bound > d
    return (f"an effect as large as the paper's ({d:+.1f}) is {'excluded' if excluded else 'not excluded'} at 95% "
            f"({side} bound {bound:+.1f})")


def design_text(paper: Paper | None, r: dict, alpha: float) -> str | None:
    """The design calculator's answer for the paper's Δ, at the family's level ``alpha``."""
    if paper is None or not r["n"]:
        return None
    if r["groups"] < 2:
        return "one training seed: the seed variance is unknown (needs ≥ 2)"
    d = detection_design(paper.delta, r, alpha=alpha)
    if not d:
        return None
    now = f"{d['at_seeds']} seeds × {d['at_pairs']:,} pairs: power {d['power_now']:.0%}"
    here = (f"{d['at_seeds']} seeds need ~{d['pairs']:,} pairs each" if d["pairs"] is not None
            else f"no number of episodes can at {d['at_seeds']} seeds")
    more = (f"{d['seeds']} seeds × {d['at_pairs']:,} pairs would" if d["seeds"] is not None
            else f"more than 50 seeds at {d['at_pairs']:,} pairs")
    return f"{now}; {here}; {more}"


def claim_results(study: Study, specs: list[dict]) -> list[tuple[list, dict | None]]:
    """Per spec: its pairs (one (full, variant) per training seed) and their ``paired_comparison`` (None
    without pairs). The family is every spec with a test (its size sets Holm's and the design's level)."""
    results = []
    for spec in specs:
        pairs = study.paired(spec["variant"], spec["suite"], spec["settings"], spec["split"], tasks=spec["tasks"])
        results.append((pairs, paired_comparison(pairs) if pairs else None))
    return results


def claim_rows(study: Study, specs: list[dict]) -> list[tuple[str, list]]:
    """The rows of ``specs``."""
    results = claim_results(study, specs)
    ps = [r["pvalue"] if r else None for _, r in results]
    holm, bh = adjust(ps, "holm"), adjust(ps, "fdr_bh")
    family = sum(r is not None for _, r in results)
    rows = []
    for spec, (pairs, r), h, b in zip(specs, results, holm, bh):
        paper = spec["paper"]
        if r is None:
            rows.append((spec["label"], [paper.text if paper else None] + [None] * 10))
            continue
        xs, ys = tuple(tuple(x) for x, _ in pairs), tuple(tuple(y) for _, y in pairs)
        lo, hi = 0.0 - r["ci"][1], 0.0 - r["ci"][0]          # full - variant; 0.0 - x: never "-0.0"
        rows.append((spec["label"], [
            paper.text if paper else None, f"{r['groups']} × {round(r['pairs_per_seed']):,}",
            Cell(r["x_rate"], ci=cell_interval(xs)), Cell(r["y_rate"], ci=cell_interval(ys)),
            Cell(0.0 - r["diff"], ci=(lo, hi)), fmt_p(r["pvalue"]), fmt_p(h), fmt_p(b),
            equivalence_text(paper, r), design_text(paper, r, ALPHA / max(family, 1)),
            claim_verdict((lo, hi), h)]))
    return rows


def _more_note(specs: list[dict]) -> str | None:
    more = sorted({f"{s['label'].split(':')[0]}: {', '.join(s['paper'].ours_more)}" for s in specs
                   if s["paper"] is not None and s["paper"].ours_more})
    return ("Where ours pools more than the paper published (the paper's figure is over the shared ones only): "
            + "; ".join(more) + ".") if more else None


def table_claims(study: Study, remedies_only: bool = False) -> Table:
    """Every claim the study measured; ``remedies_only``: the remedy pairs of Sec. III-A alone."""
    cols = [Column("Paper: full vs variant (Δ)", None), Column("Seeds × pairs", None), Column("full %", None),
            Column("Variant %", None), Column("Δ full − variant [95% CI]", None), Column("p", None),
            Column("Holm p", None), Column("BH p", None), Column("The paper's Δ on our suite", None),
            Column("Design for the paper's Δ (80% power)", None), Column("Verdict (Holm)", None)]
    specs = [s for s in claim_specs(study) if not remedies_only or s["variant"] in REMEDY_VARIANTS]
    rows = claim_rows(study, specs)
    family = sum(r[1][1] is not None for r in rows)
    notes = [(f"Family: the {family} claims of this table with a test. Holm's adjustment (statsmodels multipletests) "
              f"holds the family-wise error at {ALPHA:.0%}; BH (Benjamini-Hochberg, false discovery rate) is for "
              "reference. A verdict needs Holm p < 0.05 and the 95% interval of Δ on the same side of 0; else "
              "inconclusive at this size."), TEST_NOTE,
             ("The paper's Δ on our suite: the one-sided 95% bound of our Δ against the paper's (the equivalence "
              "half of a TOST, per row, not adjusted): excluded = an effect as large as the paper's is ruled out "
              "here, whatever the verdict on its direction."),
             (f"Design: the seed-level t test's power (noncentral t) for the paper's Δ at the family's Bonferroni "
              f"level {ALPHA:.2f}/{family} (Holm's first step), from this row's own within-seed variance of the "
              "paired differences and its seed-by-variant variance (the variance of a seed's mean difference beyond "
              "its episodes'): the pairs per seed (tasks × settings × episodes × repeats) that 80% power needs at "
              "this many training seeds, or that none can (the seed variance alone keeps it below 80%), and the "
              "seeds that would at this many pairs."),
             ("Paper figures are the published means on the tasks or settings we measured (the baseline's: RVT-2, "
              "our baseline's recipe).")]
    if (more := _more_note(specs)) is not None:
        notes.append(more)
    return Table("remedy_claims" if remedies_only else "claims",
                 "The remedy pairs of Sec. III-A" if remedies_only else "The paper's claims on our suite",
                 "Each claim of the paper that this study measured: the paper's figures (RLBench/CoppeliaSim, "
                 "published, on the tasks or settings we measured), ours paired on the episodes both variants were "
                 "evaluated on (training seed, task, setting, evaluation seed), the test clustered by training seed "
                 "and its family-wise adjustment, whether the paper's effect is excluded, the design that would "
                 "detect it, and the verdict, decided by the adjusted test and the interval, never the point "
                 "estimate.", "Claim", cols, [Block(MEASURED_LABEL + "; first column published", rows)], notes=notes)


def paired_blocks(study: Study) -> list[tuple[str, str]]:
    """The (suite, setting) of every held-out evaluation, RLBench-style first, then COLOSSEUM in the paper's order
    (its unperturbed column is the RLBench-style run, so it is not repeated)."""
    have = {(e.suite, e.setting) for e in study.evals if e.split == "test"}
    out = [("rlbench", s) for s in SETTINGS if ("rlbench", s) in have]
    out += sorted(k for k in have if k[0] == "rlbench" and k[1] not in SETTINGS)
    col = [s for s in SETTINGS if ("colosseum", s) in have and s != "none"]
    col += sorted(k[1] for k in have if k[0] == "colosseum" and k[1] not in SETTINGS)
    return out + [("colosseum", s) for s in col] + sorted(k for k in have if k[0] not in ("rlbench", "colosseum"))


def table_paired_vs_full(study: Study) -> Table:
    cols = [Column("Claim", None), Column("Pairs", None), Column("full %", None), Column("Variant %", None),
            Column("Δ (variant - full) [95% CI]", None), Column("p", None), Column("Holm p", None),
            Column("Verdict (Holm)", None)]
    variants = [v for v in ordered_variants(study.variants + [e.variant for e in study.evals]) if v != "full"]
    evaluated = {e.variant for e in study.evals}
    found = []                   # (block label, variant, pairs, comparison or None)
    seeds = sorted({s for e in study.evals for s in e.train_seeds})
    for suite, setting in paired_blocks(study):
        label = f"{suite} / {SETTINGS.get(setting, setting)} ({setting})"
        if len(seeds) > 1:
            label += f", training seeds {', '.join(map(str, seeds))}"
        for v in variants:
            if v in evaluated and study.eval(v, suite, setting) is None:
                continue          # evaluated, just not here; a variant without any result is listed as missing
            pairs = study.paired(v, suite, setting)
            found.append((label, v, pairs, paired_comparison(pairs) if pairs else None))
    holm = adjust([r["pvalue"] if r else None for *_, r in found], "holm")
    blocks: dict[str, Block] = {}
    for (label, v, pairs, r), h in zip(found, holm):
        rows = blocks.setdefault(label, Block(label, [])).rows
        if r is None:
            rows.append((v, [f"full > {v}"] + [None] * 7))
            continue
        xs, ys = tuple(tuple(x) for x, _ in pairs), tuple(tuple(y) for _, y in pairs)
        full_cell = Cell(r["x_rate"], None, len(pairs), episodes=r["n"], ci=cell_interval(xs))
        var_cell = Cell(r["y_rate"], None, len(pairs), episodes=r["n"], ci=cell_interval(ys))
        diff = Cell(r["diff"], None, len(pairs), episodes=r["n"], ci=r["ci"])
        rows.append((v, [f"full > {v}", r["n"], full_cell, var_cell, diff, fmt_p(r["pvalue"]), fmt_p(h),
                         claim_verdict((0.0 - r["ci"][1], 0.0 - r["ci"][0]), h)]))
    family = sum(r is not None for *_, r in found)
    return Table("paired_vs_full", "The paper's claims, variant versus full on shared evaluation seeds",
                 "Each variant against the full model on the episodes both were evaluated on, paired by (training "
                 "seed, task, setting, evaluation seed), pooled over tasks: success of each (95% interval), the "
                 "difference variant − full with its 95% interval, the test clustered by training seed with its "
                 "Holm-adjusted p over this table, and the verdict on the paper's claim that full beats the variant.",
                 "Variant", cols, list(blocks.values()),
                 notes=[(f"Family: the {family} rows of this table with a test (every variant in every setting), "
                         f"Holm-adjusted (family-wise error {ALPHA:.0%}). Verdict from the interval of full − "
                         "variant and the adjusted test together, never the point estimate: the interval entirely "
                         "above 0 and Holm p < 0.05 -> reproduced, entirely below 0 and Holm p < 0.05 -> "
                         "contradicted, else inconclusive at this size."), TEST_NOTE,
                        f"{MISSING}: no shared episodes (no finished run, or a store without episode outcomes)."])
