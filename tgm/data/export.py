"""Demos in other projects' formats: a LeRobotDataset (LeRobot 0.4.x, format v3.0) and a robomimic HDF5 file.

Both export every frame of every successful episode of a demo store, with the frame's ``action`` the expert's
next keyframe action (the 8-D ``tgm.core.action`` vector: xyz, Euler xyz, gripper open, ignore collisions; a
frame after the last keyframe takes the last one), a keyframe flag, the instruction, the four RGB images and
metric depth, and the proprioception ``state`` = gripper pose (xyz + quaternion xyzw) and gripper open (8 numbers).
Intrinsics follow the OpenCV pinhole convention (``tgm.sim.cameras``). The LeRobot folder is written with
pyarrow (``tgm.data.lerobot_format``), no lerobot needed (loading it with ``LeRobotDataset``: the ``lerobot`` extra);
robomimic's file needs h5py: ``pip install 'tgm-vla[robomimic]'``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tgm.data.episodes import EpisodeStore

FORMATS = ("lerobot", "robomimic")
STATE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper_open"]
ACTION_NAMES = ["x", "y", "z", "rx", "ry", "rz", "gripper_open", "ignore_collisions"]


class ExportError(RuntimeError):
    pass


def frame_actions(keyframes: np.ndarray, keyframe_actions: np.ndarray, n_frames: int) -> np.ndarray:
    """[T, 8]: for frame t the action of the first keyframe reached after t (the last one after the last)."""
    kf = np.asarray(keyframes, np.int64)
    if len(kf) == 0:
        raise ExportError("an episode without keyframes has no actions to export")
    nxt = np.searchsorted(kf, np.arange(n_frames), side="right")
    return np.asarray(keyframe_actions, np.float32)[np.minimum(nxt, len(kf) - 1)]


def keyframe_flags(keyframes, n_frames: int) -> np.ndarray:
    flags = np.zeros(n_frames, bool)
    flags[np.asarray(keyframes, np.int64)] = True
    return flags


def frame_state(ep) -> np.ndarray:
    return np.concatenate([np.asarray(ep.gripper_pose, np.float32),
                           np.asarray(ep.gripper_open, np.float32).reshape(-1, 1)], axis=1)


def _episodes(store_dir):
    store = EpisodeStore(store_dir)
    entries = store.entries()
    if not entries:
        raise ExportError(f"no successful episodes in {store_dir}")
    for entry in entries:
        yield store.load(entry)


def export_demos(store_dir, out, fmt: str) -> dict:
    """Write the demo store ``store_dir`` to ``out`` in ``fmt`` (``FORMATS``); returns a summary."""
    if fmt == "lerobot":
        return export_lerobot(store_dir, out)
    if fmt == "robomimic":
        return export_robomimic(store_dir, out)
    raise ExportError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS)}")


# ----------------------------------------------------------------------------------------------- LeRobot
def lerobot_features(camera_names, size: int) -> dict:
    feats = {}
    for cam in camera_names:
        feats[f"observation.images.{cam}"] = {"dtype": "image", "shape": (size, size, 3),
                                              "names": ["height", "width", "channels"]}
        feats[f"observation.depth.{cam}"] = {"dtype": "float32", "shape": (size, size),
                                             "names": ["height", "width"]}
    feats["observation.state"] = {"dtype": "float32", "shape": (8,), "names": STATE_NAMES}
    feats["action"] = {"dtype": "float32", "shape": (8,), "names": ACTION_NAMES}
    feats["keyframe"] = {"dtype": "bool", "shape": (1,), "names": None}
    return feats


def export_lerobot(store_dir, out) -> dict:
    """A LeRobotDataset folder at ``out`` (format v3.0, images as PNG frames, no video: no codec needed), one
    LeRobot episode per demo, the instruction as its task; camera intrinsics and extrinsics in
    ``meta/tgm_cameras.json``. Written by ``tgm.data.lerobot_format`` (pyarrow): lerobot need not be installed."""
    from tgm.data.lerobot_format import LeRobotWriter

    out = Path(out)
    if out.exists():
        raise ExportError(f"{out} exists; LeRobot writes a new dataset folder")
    writer, n_frames, cameras = None, 0, {}
    for ep in _episodes(store_dir):
        if writer is None:
            fps = int(round(ep.control_hz)) or 5
            writer = LeRobotWriter(out, fps, lerobot_features(ep.camera_names, int(ep.rgb.shape[2])),
                                   robot_type="franka_panda")
        frames = {"observation.state": frame_state(ep),
                  "action": frame_actions(ep.keyframes, ep.keyframe_actions, ep.num_frames),
                  "keyframe": keyframe_flags(ep.keyframes, ep.num_frames)}
        for c, cam in enumerate(ep.camera_names):
            frames[f"observation.images.{cam}"] = np.asarray(ep.rgb[:, c], np.uint8)
            frames[f"observation.depth.{cam}"] = np.asarray(ep.depth[:, c], np.float32)
        writer.add_episode(frames, ep.instruction)
        cameras[str(len(cameras))] = {"task": ep.task, "seed": int(ep.seed), "camera_names": list(ep.camera_names),
                                      "intrinsics": np.asarray(ep.intrinsics).tolist(),
                                      "extrinsics_first_frame": np.asarray(ep.extrinsics[0]).tolist()}
        n_frames += ep.num_frames
    writer.close()
    (out / "meta" / "tgm_cameras.json").write_text(json.dumps(cameras))
    return {"format": "lerobot", "out": str(out), "episodes": len(cameras), "frames": n_frames}


# ----------------------------------------------------------------------------------------------- robomimic
def export_robomimic(store_dir, out) -> dict:
    """One HDF5 file in robomimic's layout: ``data`` (attrs ``total``, ``env_args``) with ``demo_<i>`` groups of
    ``obs/<key>``, ``next_obs/<key>``, ``actions``, ``rewards``, ``dones`` (attrs ``num_samples``,
    ``instruction``, ``task``, ``seed``), and ``mask/<task>`` listing each task's demos. Observation keys:
    ``<camera>_image`` (uint8 H W 3), ``<camera>_depth`` (float32 H W 1), ``<camera>_intrinsics``,
    ``<camera>_extrinsics``, ``robot0_eef_pos``, ``robot0_eef_quat`` (xyzw), ``robot0_gripper_open``,
    ``robot0_joint_pos``, ``keyframe``."""
    try:
        import h5py
    except ImportError as e:
        raise ExportError("the robomimic export needs h5py: pip install 'tgm-vla[robomimic]'") from e
    from tgm.sim.registration import env_id

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    total, masks, n = 0, {}, 0
    with h5py.File(tmp, "w") as f:
        data = f.create_group("data")
        first_task = None
        for ep in _episodes(store_dir):
            first_task = first_task or ep.task
            name = f"demo_{n}"
            g = data.create_group(name)
            T = ep.num_frames
            obs = {"robot0_eef_pos": ep.gripper_pose[:, :3], "robot0_eef_quat": ep.gripper_pose[:, 3:],
                   "robot0_gripper_open": np.asarray(ep.gripper_open, np.float32).reshape(T, 1),
                   "robot0_joint_pos": ep.joint_positions,
                   "keyframe": keyframe_flags(ep.keyframes, T).astype(np.uint8).reshape(T, 1)}
            for c, cam in enumerate(ep.camera_names):
                obs[f"{cam}_image"] = np.asarray(ep.rgb[:, c], np.uint8)
                obs[f"{cam}_depth"] = np.asarray(ep.depth[:, c], np.float32)[..., None]
                obs[f"{cam}_intrinsics"] = np.repeat(np.asarray(ep.intrinsics[c], np.float32)[None], T, 0)
                obs[f"{cam}_extrinsics"] = np.asarray(ep.extrinsics[:, c], np.float32)
            for key, arr in obs.items():
                arr = np.asarray(arr)
                g.create_dataset(f"obs/{key}", data=arr, compression="gzip" if arr.ndim >= 3 else None)
                g.create_dataset(f"next_obs/{key}", data=np.concatenate([arr[1:], arr[-1:]]),
                                 compression="gzip" if arr.ndim >= 3 else None)
            g.create_dataset("actions", data=frame_actions(ep.keyframes, ep.keyframe_actions, T))
            rewards = np.zeros(T, np.float32)
            rewards[-1] = float(ep.success)
            dones = np.zeros(T, np.int64)
            dones[-1] = 1
            g.create_dataset("rewards", data=rewards)
            g.create_dataset("dones", data=dones)
            g.attrs.update({"num_samples": T, "instruction": ep.instruction, "task": ep.task, "seed": int(ep.seed),
                            "camera_names": json.dumps(list(ep.camera_names))})
            masks.setdefault(ep.task, []).append(name)
            total += T
            n += 1
        data.attrs["total"] = total
        # robomimic's EnvType.GYM_TYPE = 2: the gymnasium id builds the environment (tgm.sim.registration)
        data.attrs["env_args"] = json.dumps({"env_name": env_id(first_task), "type": 2, "env_kwargs": {}})
        for task, names in masks.items():
            f.create_dataset(f"mask/{task}", data=np.array(names, dtype="S"))
    tmp.replace(out)
    return {"format": "robomimic", "out": str(out), "episodes": n, "frames": total}
