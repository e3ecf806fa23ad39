"""The published reference numbers the tables show beside ours (``reference/*.csv``): where they are, how they
are read and how a headline claim is phrased."""

from __future__ import annotations

import csv
import os
from pathlib import Path

from tgm_reports.study import Cell

_PACKAGED_REFERENCE = Path(__file__).resolve().parent / "reference"
_SHARED_REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference"
# the headline claim (headline_claims.csv) each cleaning remedy is published with
REMEDY_CLAIMS = {
    "motion_saliency": "motion_saliency_filter_simple_tasks", "ik_retreat": "ik_retreat_open_drawer",
    "via_points": "via_point_keyframes_empty_dishwasher", "curvature_peaks": "curvature_peak_keyframes_wipe_desk",
    "clearance_offset": "clearance_offset_hockey",
}
REMEDY_TASKS = {   # the task each remedy's claim is measured on (Sec. III-A)
    "motion_saliency": "put_item_in_drawer", "ik_retreat": "open_drawer", "via_points": "empty_dishwasher",
    "curvature_peaks": "wipe_desk", "clearance_offset": "hockey",
}


def reference_dir() -> Path:
    """``$TGM_REFERENCE_DIR``, else ``../shared/reference`` beside the repository, else the packaged copy."""
    env = os.environ.get("TGM_REFERENCE_DIR")
    if env:
        return Path(env)
    if (_SHARED_REFERENCE / "rlbench_published.csv").exists():
        return _SHARED_REFERENCE
    return _PACKAGED_REFERENCE


def read_reference(name: str) -> list[dict[str, str]]:
    path = reference_dir() / name
    if not path.exists():
        path = _PACKAGED_REFERENCE / name
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _num(s: str | None) -> float | None:
    return float(s) if s not in (None, "", "-") else None


def published_cell(row: dict) -> Cell:
    return Cell(float(row["success_mean"]), _num(row.get("success_std")))


def models_in_order(rows: list[dict], key: str = "model") -> list[str]:
    """The distinct values of ``key`` in the order the file lists them."""
    seen: list[str] = []
    for r in rows:
        if r[key] not in seen:
            seen.append(r[key])
    return seen


def claims() -> dict[str, dict]:
    """``headline_claims.csv`` by claim."""
    return {r["claim"]: r for r in read_reference("headline_claims.csv")}


def claim_text(c: dict) -> str:
    unit = c["unit"]
    if unit.startswith("percent success"):
        rest = unit[len("percent success"):].strip()
        return f"{c['baseline']}% → {c['tgm_vla']}%" + (f" {rest}" if rest else "")
    return f"{c['baseline']} → {c['tgm_vla']} ({unit})"
