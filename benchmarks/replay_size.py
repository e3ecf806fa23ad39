"""Replay size: build the conventional and the optimized replay from the same demo folder; print ONE JSON line.

    python benchmarks/replay_size.py --demos DEMOS_DIR [--out DIR] [--preset quick]
    python benchmarks/replay_size.py --synthetic 20      # synthetic episodes (no simulator needed)

The conventional replay is built without cleaning (PerAct / RVT-2 practice) and stores every sample's
observation as YARR's UniformReplayBuffer does (per camera: RGB uint8 [3,H,W] + world-xyz point-cloud image
float32 [3,H,W], uncropped, plus low-dim state; uncompressed); the optimized one with the preset's replay config
(cleaning on; ``--checkers sim`` adds the PyBullet IK / collision checkers) stores each (episode, frame) once as
a compact cropped cloud. A third build, the conventional sampling in the compact layout, splits the ratio:

    bytes_ratio          = optimized / conventional                      (what the paper's 62/411 measures)
    sampling_only_ratio  = optimized / conventional-in-compact-layout    (de-duplication + cleaning alone)
    layout_only_ratio    = conventional-compact / conventional           (compact shared storage alone)

so bytes_ratio = sampling_only_ratio x layout_only_ratio. Target from the paper (62 GB / 411 GB): optimized
bytes at most 15% of conventional.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tgm.config import load_config  # noqa: E402
from tgm.data.replay.build import build_replay  # noqa: E402


def synthetic_demos(root: Path, n: int) -> None:
    from tgm.data.synthetic import make_episode, write_store

    eps = []
    for s in range(n):
        k = 6 + s % 5
        kp = [[0.05 * (j % 5), 0.04 * (j % 3) - 0.04, 0.03 + 0.03 * (j % 4)] for j in range(k)]
        eps.append(make_episode("synthetic", s, keyframe_positions=kp, frames_per_segment=[15 + (j * 7 + s) % 11
                                                                                            for j in range(k)],
                                size=32, cameras=4, gripper_toggles=(1, 3)))
    write_store(root, eps)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=Path, help="episode store folder (tgm demos output)")
    ap.add_argument("--synthetic", type=int, default=0, help="generate this many synthetic episodes instead")
    ap.add_argument("--out", type=Path, default=None, help="where to build the replays (default: a temp folder)")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--set", action="append", default=[], help="config override, e.g. replay.max_points=4096")
    ap.add_argument("--keep", action="store_true", help="keep the built replays")
    ap.add_argument("--sweep", default="", help="also report the ratios for these N (demo_aug_every), e.g. 10,5,2")
    ap.add_argument("--checkers", default="none", choices=["none", "sim"],
                    help="physics checkers for the optimized replay's IK-retreat / via-point remedies")
    args = ap.parse_args(argv)
    if args.demos is None and not args.synthetic:
        ap.error("give --demos DIR (or --synthetic N)")
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="replay_size_"))
    work.mkdir(parents=True, exist_ok=True)
    demos = args.demos
    if demos is None:
        demos = work / "demos"
        synthetic_demos(demos, args.synthetic)
    cfg = load_config(args.preset, "full", args.set).replay
    conv_cfg = cfg.model_copy(update={"strategy": "conventional", "clean": False,
                                      "observation_layout": "per_camera_images"})
    conv_compact_cfg = conv_cfg.model_copy(update={"observation_layout": "compact"})
    opt_cfg = cfg.model_copy(update={"strategy": "optimized", "observation_layout": "compact"})
    res = {"benchmark": "replay_size", "demos": str(demos), "preset": args.preset,
           "demo_aug_every": cfg.demo_aug_every, "max_points": cfg.max_points, "checkers": args.checkers}
    builds = (("conventional", conv_cfg, None), ("conventional_compact", conv_compact_cfg, None),
              ("optimized", opt_cfg, args.checkers))
    for name, c, ck in builds:
        t0 = time.perf_counter()
        m = build_replay(demos, c, work / name, checkers=ck)
        if name == "conventional" and not args.keep:
            shutil.rmtree(work / name, ignore_errors=True)   # the big one: measured, not kept
        res[name] = {"bytes": m["bytes_on_disk"], "bytes_observations": m["bytes_observations"],
                     "observation_layout": m["storage"]["observation_layout"], "compressed": False,
                     "samples": m["num_samples"], "observations": m["num_observations"],
                     "unique_pairs": m["num_unique_pairs"], "per_kind": m["counts_per_kind"],
                     "build_s": round(time.perf_counter() - t0, 3), "episodes": m["inputs"]["episodes"],
                     "temporal_histogram_normalized": m["temporal_histogram_normalized"],
                     "cleaned": {r: v["num_changed"] for r, v in m["cleaning"]["remedies"].items()}}
    res["bytes_ratio"] = round(res["optimized"]["bytes"] / max(res["conventional"]["bytes"], 1), 4)
    res["sampling_only_ratio"] = round(res["optimized"]["bytes"] / max(res["conventional_compact"]["bytes"], 1), 4)
    res["layout_only_ratio"] = round(res["conventional_compact"]["bytes"] / max(res["conventional"]["bytes"], 1), 4)
    res["samples_ratio"] = round(res["optimized"]["samples"] / max(res["conventional"]["samples"], 1), 4)
    res["target_bytes_ratio"] = 0.15
    if args.sweep:
        res["sweep"] = {}
        for n in [int(x) for x in args.sweep.split(",") if x.strip()]:
            row = {}
            for name, c, ck in builds:
                m = build_replay(demos, c.model_copy(update={"demo_aug_every": n}), work / f"{name}_n{n}",
                                 checkers=ck)
                row[name] = {"bytes": m["bytes_on_disk"], "samples": m["num_samples"]}
                shutil.rmtree(work / f"{name}_n{n}", ignore_errors=True)
            row["bytes_ratio"] = round(row["optimized"]["bytes"] / max(row["conventional"]["bytes"], 1), 4)
            row["sampling_only_ratio"] = round(row["optimized"]["bytes"] /
                                               max(row["conventional_compact"]["bytes"], 1), 4)
            res["sweep"][str(n)] = row
    try:
        from tgm.data.keyframes import store_keyframe_agreement
        res["keyframe_agreement"] = store_keyframe_agreement(demos, tolerance_frames=2)
    except Exception as e:  # noqa: BLE001 - diagnostic extra, never fails the benchmark
        res["keyframe_agreement"] = f"unavailable: {type(e).__name__}: {e}"
    res["meets_target"] = res["bytes_ratio"] <= 0.15
    if not args.keep and not args.out:
        shutil.rmtree(work, ignore_errors=True)
    print(json.dumps(res, sort_keys=True))
    return res


if __name__ == "__main__":
    main()
