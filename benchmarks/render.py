"""Renderer speed: three orthographic views of 65k points, torch (one thread) against a straightforward numpy
z-buffer, at 128 and 224 px, with and without the colour-inversion stream. Prints one JSON line.

    python benchmarks/render.py [--points 65536] [--repeats 20]

The numpy reference is the obvious vectorised implementation (no Python per-point loop): per view, a lexsort of
(depth, pixel) and the first point of each pixel; the faster of that and ``np.minimum.at`` over packed keys is
reported as the baseline, so the speedup is against numpy's best, not a straw man.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without install
from tgm.core.bounds import SCENE_BOUNDS
from tgm.model.render import _VIEW_AXES, VIEWS, render_views


def numpy_render_lexsort(pts, rgb, bounds, size, invert):
    lo, hi = np.asarray(bounds[:3]), np.asarray(bounds[3:])
    n = (pts - lo) / (hi - lo)
    keep = np.all((n >= 0) & (n <= 1), axis=1)
    n, col = n[keep], rgb[keep].astype(np.float32) / 255.0
    out = np.zeros((len(VIEWS), 8 + (3 if invert else 0), size, size), np.float32)
    for vi, view in enumerate(VIEWS):
        (au, fu), (av, fv), (ad, fd) = _VIEW_AXES[view]
        u = 1 - n[:, au] if fu else n[:, au]
        v = 1 - n[:, av] if fv else n[:, av]
        d = 1 - n[:, ad] if fd else n[:, ad]
        pix = np.clip((v * size).astype(np.int64), 0, size - 1) * size + np.clip((u * size).astype(np.int64), 0,
                                                                               size - 1)
        order = np.lexsort((d, pix))
        sp = pix[order]
        first = np.ones(len(sp), bool)
        first[1:] = sp[1:] != sp[:-1]
        win, wp = order[first], sp[first]
        img = out[vi].reshape(out.shape[1], -1)
        img[0:3, wp] = col[win].T
        img[3, wp] = d[win]
        img[4:7, wp] = n[win].T
        img[7, wp] = 1.0
        if invert:
            img[8:11, wp] = 1.0 - col[win].T
    return out


def numpy_render_minimum_at(pts, rgb, bounds, size, invert):
    lo, hi = np.asarray(bounds[:3]), np.asarray(bounds[3:])
    n = (pts - lo) / (hi - lo)
    keep = np.nonzero(np.all((n >= 0) & (n <= 1), axis=1))[0]
    nk = n[keep]
    col = rgb.astype(np.float32) / 255.0
    out = np.zeros((len(VIEWS), 8 + (3 if invert else 0), size, size), np.float32)
    empty = np.iinfo(np.int64).max
    for vi, view in enumerate(VIEWS):
        (au, fu), (av, fv), (ad, fd) = _VIEW_AXES[view]
        u = 1 - nk[:, au] if fu else nk[:, au]
        v = 1 - nk[:, av] if fv else nk[:, av]
        d = 1 - nk[:, ad] if fd else nk[:, ad]
        pix = np.clip((v * size).astype(np.int64), 0, size - 1) * size + np.clip((u * size).astype(np.int64), 0,
                                                                               size - 1)
        keys = ((d * ((1 << 20) - 1)).astype(np.int64) << 32) | keep
        zbuf = np.full(size * size, empty, np.int64)
        np.minimum.at(zbuf, pix, keys)
        wp = np.nonzero(zbuf != empty)[0]
        win = zbuf[wp] & ((1 << 32) - 1)
        img = out[vi].reshape(out.shape[1], -1)
        img[0:3, wp] = col[win].T
        img[3, wp] = (zbuf[wp] >> 32) / ((1 << 20) - 1)
        img[4:7, wp] = n[win].T
        img[7, wp] = 1.0
        if invert:
            img[8:11, wp] = 1.0 - col[win].T
    return out


def timeit(fn, repeats):
    fn()  # warm up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(ts))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=65536)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    lo, hi = np.array(SCENE_BOUNDS[:3]), np.array(SCENE_BOUNDS[3:])
    # a cloud shaped like a tabletop scene: most points on the table plane, the rest on objects; 5% outside
    pts = lo + rng.random((args.points, 3)) * (hi - lo)
    pts[: args.points // 2, 2] = rng.normal(0.0, 0.003, args.points // 2)
    pts[: args.points // 20] += 1.0
    pts = pts.astype(np.float32)
    rgb = rng.integers(0, 256, (args.points, 3)).astype(np.uint8)
    tp, tc = torch.from_numpy(pts), torch.from_numpy(rgb)

    figures = {"points": args.points, "views": len(VIEWS), "threads": 1}
    for size in (128, 224):
        for invert in (False, True):
            tag = f"{size}px_{'invert' if invert else 'rgb'}"
            t_torch = timeit(lambda: render_views(tp, tc, SCENE_BOUNDS, size, invert=invert), args.repeats)
            t_lex = timeit(lambda: numpy_render_lexsort(pts, rgb, SCENE_BOUNDS, size, invert), args.repeats)
            t_min = timeit(lambda: numpy_render_minimum_at(pts, rgb, SCENE_BOUNDS, size, invert), args.repeats)
            figures[f"torch_ms_{tag}"] = round(t_torch, 2)
            figures[f"numpy_lexsort_ms_{tag}"] = round(t_lex, 2)
            figures[f"numpy_minimum_at_ms_{tag}"] = round(t_min, 2)
            figures[f"speedup_{tag}"] = round(min(t_lex, t_min) / t_torch, 2)
    # the two implementations agree on which point wins (same rgb image)
    ref = numpy_render_lexsort(pts, rgb, SCENE_BOUNDS, 128, True)
    ours = render_views(tp, tc, SCENE_BOUNDS, 128, invert=True)
    figures["max_abs_diff_rgb_vs_numpy"] = float(np.abs(ours.rgb[0].numpy() - ref[:, 0:3]).max())
    figures["min_speedup"] = min(v for k, v in figures.items() if k.startswith("speedup_"))
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
