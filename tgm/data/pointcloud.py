"""The observation geometry now lives in ``tgm.core.pointcloud`` (below the data and the model layers); this name
stays for ``tgm.model.policy``'s import until that module takes the core one."""

from tgm.core.pointcloud import crop_mask, depth_to_points, fuse_cameras, subsample

__all__ = ["crop_mask", "depth_to_points", "fuse_cameras", "subsample"]
