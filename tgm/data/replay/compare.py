"""Comparing two replay folders: a table of sizes, counts and temporal balance, and their temporal histograms."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from tgm.core.io import atomic_write_bytes
from tgm.data.replay.format import LAYOUTS
from tgm.data.sampling import KINDS


def _entropy(hist) -> float:
    h = np.asarray(hist, np.float64)
    if h.sum() <= 0:
        return 0.0
    p = h[h > 0] / h.sum()
    return float(-(p * np.log2(p)).sum())


def compare_replays(a, b, png_path=None) -> dict:
    """Compare two replay folders: ``{"rows": [{metric, a, b, b_over_a}], "png": path | None, "table": str}``.

    The PNG shows the two temporal histograms (fraction of samples per target keyframe position) side by side.
    """
    ma, mb = (json.loads((Path(x) / "manifest.json").read_text()) for x in (a, b))

    def row(metric, va, vb):
        ratio = (vb / va) if isinstance(va, (int, float)) and isinstance(vb, (int, float)) and va else None
        return {"metric": metric, "a": va, "b": vb, "b_over_a": None if ratio is None else round(ratio, 4)}

    sa, sb = ma.get("storage", {}), mb.get("storage", {})
    rows = [row("strategy", ma["strategy"], mb["strategy"]),
            row("observation_layout", sa.get("observation_layout", "compact"), sb.get("observation_layout",
                                                                                       "compact")),
            row("bytes_on_disk", ma["bytes_on_disk"], mb["bytes_on_disk"]),
            row("num_samples", ma["num_samples"], mb["num_samples"]),
            *[row(f"observation_data_bytes[{lay}]", sa["observation_data_bytes_by_layout"][lay],
                  sb["observation_data_bytes_by_layout"][lay])
              for lay in LAYOUTS if sa.get("observation_data_bytes_by_layout") and
              sb.get("observation_data_bytes_by_layout")],
            row("num_observations", ma["num_observations"], mb["num_observations"]),
            row("num_unique_pairs", ma["num_unique_pairs"], mb["num_unique_pairs"]),
            row("duplicate_samples", ma["num_samples"] - ma["num_unique_pairs"],
                mb["num_samples"] - mb["num_unique_pairs"])]
    for k in KINDS:
        rows.append(row(f"samples[{k}]", ma["counts_per_kind"].get(k, 0), mb["counts_per_kind"].get(k, 0)))
    for t in sorted(set(ma["counts_per_task"]) | set(mb["counts_per_task"])):
        rows.append(row(f"samples[{t}]", ma["counts_per_task"].get(t, 0), mb["counts_per_task"].get(t, 0)))
    for name, key in (("temporal_entropy_bits", "temporal_histogram"),
                      ("temporal_entropy_normalized_bits", "temporal_histogram_normalized")):
        rows.append(row(name, round(_entropy(ma[key]), 4), round(_entropy(mb[key]), 4)))

    def late_early(h):
        h = np.asarray(h, np.float64)
        half = len(h) // 2
        return round(float(h[half:].sum() / h[:half].sum()), 4) if half and h[:half].sum() > 0 else None

    rows.append(row("late_over_early_normalized", late_early(ma["temporal_histogram_normalized"]),
                    late_early(mb["temporal_histogram_normalized"])))
    out = {"a": str(a), "b": str(b), "rows": rows, "png": None}
    if png_path is not None:
        out["png"] = str(_plot_histograms(ma, mb, Path(png_path), str(a), str(b)))
    out["table"] = format_table(rows)
    return out


def format_table(rows: list[dict]) -> str:
    cells = [["metric", "a", "b", "b/a"]] + [[str(r["metric"]), str(r["a"]), str(r["b"]),
                                               "" if r["b_over_a"] is None else f"{r['b_over_a']:.3f}"] for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(4)]
    lines = ["  ".join(c[i].ljust(widths[i]) for i in range(4)) for c in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _plot_histograms(ma: dict, mb: dict, png: Path, label_a: str, label_b: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, key, xlabel in ((axes[0], "temporal_histogram", "target keyframe position"),
                            (axes[1], "temporal_histogram_normalized", "target position / keyframes (tenths)")):
        ha, hb = np.asarray(ma[key], float), np.asarray(mb[key], float)
        n = max(len(ha), len(hb))
        ha, hb = np.pad(ha, (0, n - len(ha))), np.pad(hb, (0, n - len(hb)))
        x = np.arange(n)
        ax.bar(x - 0.2, ha / max(ha.sum(), 1), width=0.4, label=f"{ma['strategy']} ({int(ha.sum())})")
        ax.bar(x + 0.2, hb / max(hb.sum(), 1), width=0.4, label=f"{mb['strategy']} ({int(hb.sum())})")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fraction of samples")
        ax.legend(fontsize=8)
    fig.suptitle(f"temporal histograms: {Path(label_a).name} vs {Path(label_b).name}", fontsize=10)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(png, buf.getvalue())
    return png
