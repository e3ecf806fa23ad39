"""Pictures a person would rather look at than read: keyframe sheets of an episode."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def keyframe_sheet(ep, path: str | Path) -> Path:
    """One row per keyframe (frame 0 first), one column per camera, labelled."""
    import cv2

    frames = [0, *[int(k) for k in ep.keyframes]]
    rows = []
    for i, t in enumerate(frames):
        tiles = []
        for c, name in enumerate(ep.camera_names):
            tile = cv2.cvtColor(np.ascontiguousarray(ep.rgb[t, c]), cv2.COLOR_RGB2BGR)
            tile = cv2.resize(tile, (192, 192), interpolation=cv2.INTER_NEAREST)
            label = f"{name} t={t}" + ("" if i == 0 else f" kf{i - 1}")
            cv2.putText(tile, label, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.concatenate(tiles, axis=1))
    sheet = np.concatenate(rows, axis=0)
    header = np.zeros((22, sheet.shape[1], 3), np.uint8)
    cv2.putText(header, f"{ep.task} seed={ep.seed}: {ep.instruction}"[:110], (4, 15), cv2.FONT_HERSHEY_SIMPLEX,
                0.45, (255, 255, 255), 1, cv2.LINE_AA)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate([header, sheet], axis=0))
    return path
