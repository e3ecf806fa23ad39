"""The sampling-efficiency tables (Sec. III-A): replay bytes, split into what the sampling does at an equal storage
layout and what the compact layout adds, and the training wall time each variant needs to reach the baseline's
final in-training validation success."""

from __future__ import annotations

from tgm_reports.curves import seed_curve, time_to_reach
from tgm_reports.reference import claims
from tgm_reports.study import Cell, Study
from tgm_reports.tables import (
    MEASURED_LABEL,
    PUBLISHED_LABEL,
    Block,
    Column,
    Table,
    _int,
    fmt_bytes,
    fmt_duration,
    ordered_variants,
)
from tgm.track.contract import BYTES, SAMPLES, samples_metric

WIDE, COMPACT = "per_camera_images", "compact"      # tgm.config.ReplayConfig.observation_layout


def _pct(a: float | None, b: float | None) -> str | None:
    return f"{100 * a / b:.0f}%" if a is not None and b else None


def sampling_replay(study: Study) -> Table:
    cols = [Column("Size", None), Column("Observations, per-camera layout", None),
            Column("Observations, compact layout", None), Column("Samples", None), Column("Keyframe samples", None),
            Column("Demo-aug samples", None), Column("Size vs conventional", None),
            Column("Sampling alone (same layout)", None), Column("Sampling + compact layout", None)]
    strategies = [s for s in ("conventional", "optimized") if s in study.replays] + \
        sorted(s for s in study.replays if s not in ("conventional", "optimized"))
    for s in ("conventional", "optimized"):
        if s not in strategies:
            strategies.append(s)
    conv = study.replays.get("conventional")
    conv_b = conv.metrics.get(BYTES) if conv else None
    conv_wide = conv.layout_bytes.get(WIDE) if conv else None
    rows = []
    for s in strategies:
        r = study.replays.get(s)
        m = r.metrics if r else {}
        wide, compact = (r.layout_bytes.get(WIDE), r.layout_bytes.get(COMPACT)) if r else (None, None)
        rows.append((s, [fmt_bytes(m.get(BYTES)), fmt_bytes(wide), fmt_bytes(compact), _int(m.get(SAMPLES)),
                         _int(m.get(samples_metric("keyframe"))), _int(m.get(samples_metric("demo_aug"))),
                         _pct(m.get(BYTES), conv_b), _pct(wide, conv_wide), _pct(compact, conv_wide)]))
    c = claims().get("replay_buffer_storage")
    prow = []
    if c:
        ratio = f"{100 * float(c['tgm_vla']) / float(c['baseline']):.0f}%"
        prow = [("conventional", [f"{c['baseline']} {c['unit']}"] + [None] * 5 + ["100%", None, None]),
                ("optimized (TGM-VLA)", [f"{c['tgm_vla']} {c['unit']}"] + [None] * 5 + [ratio, None, None])]
    return Table("sampling_replay", "Sampling efficiency: replay buffer",
                 "Replay buffer size and sample counts, conventional (every N-th frame, keyframes duplicated) vs "
                 "optimized (no duplicated keyframes, cyclic alternation) sampling; the observation bytes of each "
                 "replay in both storage layouts separate what the sampling saves from what the layout saves.",
                 "Strategy", cols, [Block(MEASURED_LABEL, rows), Block(PUBLISHED_LABEL, prow)],
                 notes=[("Observations: the data bytes of the replay's stored observations in the per-camera layout "
                         "(YARR's: RGB and point-cloud image per camera, uncompressed; what the paper's 411 GB "
                         "measures) and in the compact one (the fused, cropped cloud); one of the two is written, the "
                         "other computed by the build. Sampling alone = the replay's per-camera bytes / the "
                         "conventional replay's; sampling + compact layout = its compact bytes / the conventional "
                         "replay's per-camera bytes. Size: the files on disk, headers included.")])


def sampling_training(study: Study) -> Table:
    seeds_of = {v: [tr for (var, _), tr in sorted(study.train_runs.items()) if var == v]
                for v in {var for var, _ in study.train_runs}}
    base = seeds_of.get("baseline", [])
    split = "val" if any(tr.val_success for tr in base) else "train"
    base_curve = seed_curve(base, split)
    target = base_curve[-1][1] if base_curve else None
    which = "validation" if split == "val" else "training-seed"
    cols = [Column("Replay", None), Column("Training wall time", None), Column(f"Final {which} success"),
            Column(f"Time to baseline's final {which} success", None)]
    rows = []
    for v in ordered_variants(study.variants + list(seeds_of)):
        trs = seeds_of.get(v, [])
        tr = trs[0] if trs else None
        curve = seed_curve(trs, split)
        strategy = (tr.strategy if tr and tr.strategy else ("conventional" if v == "baseline" else "optimized"))
        reached = time_to_reach(trs, target, split) if trs else None
        reach_txt = fmt_duration(reached) if reached is not None else (
            "not reached" if curve and target is not None else None)
        walls = [t.wall_time_s for t in trs if t.wall_time_s is not None]
        rows.append((v, [strategy, fmt_duration(sum(walls) / len(walls)) if walls else None,
                         Cell(curve[-1][1]) if curve else None, reach_txt]))
    c = claims().get("training_time")
    prow = []
    if c:
        prow = [("baseline (conventional)", ["conventional", f"{c['baseline']} {c['unit']}", None, None]),
                ("TGM-VLA (optimized)", ["optimized", f"{c['tgm_vla']} {c['unit']}", None, None])]
    note = (f"Baseline's final {which} success: {target:.1f}%." if target is not None
            else f"Baseline's final {which} success: not available.")
    return Table("sampling_training", "Sampling efficiency: training time",
                 f"Training wall time per variant and the wall time each variant needed to reach the baseline's "
                 f"final {which} success (the in-training closed-loop checks, averaged over tasks and training "
                 f"seeds).", "Variant", cols, [Block(MEASURED_LABEL, rows), Block(PUBLISHED_LABEL, prow)],
                 notes=[note, ("Wall times: mean over training seeds. The in-training checks run few episodes per "
                               "task (a diagnostic), so the curve moves in coarse steps.")])
