"""Compile a study's tables and plots from MLflow alone.

    python -m reports.compile --experiment tgm --out reports/out [--tracking-uri URI] [--parent RUN_ID]

Deleting the output and compiling again gives byte-identical files (no timestamps, sorted inputs, fixed
plotting style, PNGs without software/date metadata).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from tgm_reports import plots, sampling, tables
from tgm_reports.claims import table_claims, table_paired_vs_full
from tgm_reports.design import table_design
from tgm_reports.failures import failure_table, load_records
from tgm_reports.study import Study, load_study

# how the report infers (methods and their calibration), after the tables of every report
METHOD_NOTE = Path(__file__).with_name("method_note.md")
# the report's tables in its order: the claims and the next study's design first, then the paper's tables
ALL_TABLES = (table_claims, table_design, tables.table1_rlbench, tables.table2_colosseum,
              tables.table3_color_inversion, table_paired_vs_full, sampling.sampling_replay, sampling.sampling_training,
              tables.cleaning_remedies, tables.table_diagnosis)


def build_tables(study: Study) -> list[tables.Table]:
    return [f(study) for f in ALL_TABLES]


def remedy_tables(study: Study) -> list[tables.Table]:
    """Sec. III-A's remedy pairs from a study of full against the wo_<remedy> variants: claims, then cleaning."""
    return [table_claims(study, remedies_only=True),
            dataclasses.replace(tables.cleaning_remedies(study), key="remedy_cleaning")]


def _study_head(study: Study) -> list[str]:
    variants = ', '.join(tables.ordered_variants(study.variants)) or '—'
    return [f"Study run: `{study.parent_id}`. Variants: {variants}.", ""] + provenance_lines(study.provenance)


def write_study(study: Study, out_dir: str | Path, markdown: str = "report.md",
                remedies: Study | None = None, failures: dict | None = None) -> dict[str, Path]:
    """Every table (md, tex, csv), the figures and one Markdown file; ``remedies``: a second study whose remedy
    pairs (Sec. III-A) get their own section, headed by the run that made them."""
    out = Path(out_dir)
    (out / "tables").mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    md_all = [f"# Report: {study.parent_name or study.parent_id} (experiment {study.experiment})", "",
              *_study_head(study)]

    def emit(t: tables.Table) -> None:
        for ext, render in (("md", tables.to_markdown), ("tex", tables.to_latex), ("csv", tables.to_csv)):
            p = out / "tables" / f"{t.key}.{ext}"
            p.write_text(render(t), encoding="utf-8")
            written[f"tables/{t.key}.{ext}"] = p
        md_all.append(tables.to_markdown(t))

    seeds = {v: study.train_seeds(v) for v in tables.ordered_variants(study.variants) if len(study.train_seeds(v)) > 1}
    if seeds:
        md_all += ["Training seeds: " + "; ".join(f"{v}: {', '.join(map(str, s))}" for v, s in seeds.items())
                   + " (cells pool their episodes; ± and tests are over the training seeds, whose variance the "
                   "intervals carry).", ""]
    if study.warnings:
        md_all += ["Warnings:", ""] + [f"- {w}" for w in study.warnings] + [""]
    if study.failed:
        md_all += [f"Unfinished runs (their cells are marked {tables.MISSING}): "
                   + ", ".join(f"`{n}`" for n in study.failed), ""]
    for t in build_tables(study):
        emit(t)
    if failures:   # the episode records' failure analysis (tgm_reports.failures)
        emit(failure_table(failures))
    if remedies is not None:
        md_all += [f"## Sec. III-A: the remedy pairs (experiment {remedies.experiment})", "",
                   "Full against each wo_<remedy> on the task that remedy targets, from their own study:", "",
                   *_study_head(remedies)]
        for t in remedy_tables(remedies):
            emit(t)
    figs = plots.write_plots(study, out / "figures")
    for name, p in figs.items():
        written[f"figures/{name}"] = p
    md_all += [METHOD_NOTE.read_text(encoding="utf-8"), "## Figures", ""]
    md_all += [f"![{n}](figures/{n})" for n in sorted(figs)]
    p = out / markdown
    p.write_text("\n".join(md_all) + "\n", encoding="utf-8")
    written[markdown] = p
    return dict(sorted(written.items()))


def provenance_lines(prov: dict) -> list[str]:
    """The run behind the tables: command, commit, machine, start and wall time (from the study run)."""
    if not prov:
        return []
    import shlex

    commit = (prov.get("commit") or "unknown")[:12] + (" (uncommitted changes)" if prov.get("dirty") else "")
    return ["| run | |", "|---|---|",
            f"| command | `{shlex.join(prov.get('command') or [])}` |",
            f"| commit | `{commit}` |",
            f"| machine | {prov.get('machine') or 'unknown'} (runner: {prov.get('runner') or 'local'}) |",
            f"| started | {prov.get('started') or 'unknown'} |",
            *([f"| stages | {prov['stages']}, {prov['reused']} of them reused from an earlier run (their time is "
               f"not in this run's wall time) |"] if prov.get("reused") else []),
            f"| wall time | {_wall_text(prov)} |", "",
            *([] if "GPUs:" in (prov.get("machine") or "") else
              ["No GPU took part in this run (CPU only), so it has no bf16 or GPU-throughput figures.", ""])]


def _wall_text(prov: dict) -> str:
    wall, so_far = prov.get("wall_time_s"), prov.get("to_last_stage_s")
    if wall:
        return f"{wall / 60:.1f} min ({prov.get('status', '').lower()})"
    if so_far:     # the study run is still open: its own report stage compiled this
        return f"at least {so_far / 60:.1f} min (to its last finished stage; the study run was still open)"
    return f"— ({prov.get('status', '').lower()})"


def compile_report(experiment: str, out_dir: str | Path, tracking_uri: str | None = None,
                   parent_run_id: str | None = None, log_to_parent: bool = False,
                   markdown: str = "report.md", remedies_experiment: str | None = None) -> dict[str, Path]:
    """Read the study (latest parent run of ``experiment`` unless ``parent_run_id``) from MLflow and write
    tables (md, tex, csv), figures (png) and ``report.md`` under ``out_dir``. Returns {relative name: path}.
    ``remedies_experiment``: the latest study of that experiment (same store) adds the remedy pairs.
    ``log_to_parent`` also logs the output folder to the parent run under ``report/``."""
    study = load_study(experiment, tracking_uri, parent_run_id)
    remedies = load_study(remedies_experiment, tracking_uri) if remedies_experiment else None
    written = write_study(study, out_dir, markdown, remedies,
                          failures=load_records(experiment, tracking_uri, study.parent_id))
    if log_to_parent:
        from tgm.track import Tracker

        Tracker(tracking_uri, experiment, create=False).log_artifact(study.parent_id, out_dir, "report")
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", default="tgm")
    ap.add_argument("--out", required=True)
    ap.add_argument("--tracking-uri", default=None)
    ap.add_argument("--parent", default=None, help="parent (study) run id; default: the latest")
    ap.add_argument("--log-to-parent", action="store_true")
    a = ap.parse_args(argv)
    written = compile_report(a.experiment, a.out, a.tracking_uri, a.parent, a.log_to_parent)
    print(json.dumps({k: str(v) for k, v in written.items()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
