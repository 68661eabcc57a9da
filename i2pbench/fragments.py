"""Fusing a window of depth frames into one point-cloud fragment.

Two methods, chosen by the protocol's ``pairs.fusion``:

- ``backproject`` (default): back-project every ``fusion_pixel_stride``-th pixel of each frame,
  move it into the window's first camera frame and keep one barycentre per 2.5 cm voxel. Measured
  on the shared redkitchen frames (25-frame windows, 2 cores): 0.15 s per window at stride 2
  (~24k points), 1.8 s at stride 1 (~27k points: the extra voxels are isolated edge/flying pixels).
- ``tsdf``: open3d's ``VoxelBlockGrid`` (the legacy ScalableTSDFVolume returns no points in open3d
  0.20) at ``tsdf_voxel_m``, surface points extracted, then the same 2.5 cm barycentres. 0.47 s per
  window at 1.25 cm and only ~13k points: it smooths away thin structure and costs 3x the time, so
  it is an option, not the default. ``i2pbench bench prepare --fusion tsdf`` measures it.
"""

from __future__ import annotations

import numpy as np

from .files import DEPTH_INVALID_VALUES
from .geometry import backproject_depth, invert_rigid, transform_points, voxel_barycentres
from .types import Intrinsics


def fuse_backproject(
    depths_m: list[np.ndarray],
    world_from_cams: list[np.ndarray],
    intrinsics: Intrinsics,
    voxel_size_m: float,
    pixel_stride: int = 2,
) -> np.ndarray:
    """Fuse depth frames by back-projection and voxel barycentres.

    Args:
        depths_m: K depth maps, each (H, W) float32 metres with 0 = invalid.
        world_from_cams: K (4, 4) camera-to-world poses; the first is the fragment frame.
        intrinsics: depth camera intrinsics.
        voxel_size_m: output voxel size (metres).
        pixel_stride: back-project every ``pixel_stride``-th row and column.

    Returns:
        (N, 3) float32 points in the first camera's frame, one per occupied voxel.
    """
    frag_from_world = invert_rigid(world_from_cams[0])
    clouds = []
    for depth, world_from_cam in zip(depths_m, world_from_cams):
        pts, _ = backproject_depth(depth, intrinsics, pixel_stride)
        clouds.append(transform_points(frag_from_world @ world_from_cam, pts.astype(np.float64)))
    if not clouds:
        return np.zeros((0, 3), np.float32)
    return voxel_barycentres(clouds, voxel_size_m)


def fuse_tsdf(
    depths_raw: list[np.ndarray],
    world_from_cams: list[np.ndarray],
    intrinsics: Intrinsics,
    voxel_size_m: float,
    tsdf_voxel_m: float = 0.0125,
    depth_scale: float = 1000.0,
    max_depth_m: float = 6.0,
) -> np.ndarray:
    """Fuse raw uint16 depth frames with open3d's VoxelBlockGrid TSDF, then voxel barycentres.

    Args:
        depths_raw: K (H, W) uint16 raw depth maps (65535 is treated as invalid).
        world_from_cams: K (4, 4) poses; the first is the fragment frame.

    Returns:
        (N, 3) float32 surface points in the first camera's frame.
    """
    import open3d as o3d

    frag_from_world = invert_rigid(world_from_cams[0])
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"), attr_dtypes=(o3d.core.float32, o3d.core.float32),
        attr_channels=((1), (1)), voxel_size=tsdf_voxel_m, block_resolution=8, block_count=40000,
    )
    k = o3d.core.Tensor(intrinsics.matrix)
    for raw, world_from_cam in zip(depths_raw, world_from_cams):
        d = raw.copy()
        d[np.isin(d, DEPTH_INVALID_VALUES)] = 0   # open3d reads 0 as "no depth"
        image = o3d.t.geometry.Image(o3d.core.Tensor(d))
        # open3d wants the extrinsic cam_from_fragment
        extrinsic = o3d.core.Tensor(invert_rigid(frag_from_world @ world_from_cam))
        blocks = vbg.compute_unique_block_coordinates(image, k, extrinsic, depth_scale, max_depth_m, 4.0)
        vbg.integrate(blocks, image, k, extrinsic, depth_scale, max_depth_m, 4.0)
    pcd = vbg.extract_point_cloud(weight_threshold=3.0)
    pts = pcd.point.positions.numpy() if "positions" in pcd.point else np.zeros((0, 3), np.float32)
    return voxel_barycentres(pts, voxel_size_m)
