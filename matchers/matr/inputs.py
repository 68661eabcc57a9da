"""From one image/cloud pair to the tensors 2D3D-MATR consumes (docs/protocol.md sections 3, 4 and 6).

Everything here is numpy/scipy in the data pipeline (no compiled extension): the gray image, the
optional down-scaling of the CPU presets, the training augmentation, the graph pyramid, the point
and image patches and, for training, the pixel-point and patch-level ground truth.

Down-scaling (CPU presets, ``scale`` s > 1): the colour image is area-averaged (``cv2.INTER_AREA``),
the depth takes the full-resolution pixel nearest to each block centre (``depth[s//2::s, s//2::s]``;
averaging depth would invent surfaces at edges) and the intrinsics follow the pixel-centre
convention, ``f' = f / s``, ``c' = (c + 0.5) / s - 0.5``. A low-resolution pixel u' is reported to
the harness at full resolution as ``u = s u' + (s - 1) / 2``. Ground-truth 2D radii are given in
full-resolution pixels (8 px etc.) and divided by s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import torch
from scipy.spatial.transform import Rotation

from i2pbench.geometry import backproject_depth, invert_rigid, transform_points
from i2pbench.groundtruth import pixel_point_mutual
from i2pbench.patches import patch_ground_truth, point_patches
from i2pbench.subsample import subsample_levels
from i2pbench.types import Intrinsics

from .pyramid import build_pyramid

GRAY_WEIGHTS = np.array([0.2125, 0.7154, 0.0721])  # skimage.color.rgb2gray


def gray_image(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) float32 gray in [0, 1] minus its scalar mean (the reference loader)."""
    g = (np.asarray(rgb, np.float64) / 255.0) @ GRAY_WEIGHTS
    return (g - g.mean()).astype(np.float32)


def scaled_intrinsics(intr: Intrinsics, scale: int) -> Intrinsics:
    """Intrinsics of the image down-scaled by the integer ``scale`` (pixel-centre convention)."""
    if scale == 1:
        return intr
    return Intrinsics(intr.fx / scale, intr.fy / scale, (intr.cx + 0.5) / scale - 0.5, (intr.cy + 0.5) / scale - 0.5,
                      intr.width // scale, intr.height // scale)


def downscale(rgb: np.ndarray, depth: np.ndarray | None, scale: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Area-averaged colour and block-centre depth at 1 / ``scale`` (see the module docstring)."""
    if scale == 1:
        return rgb, depth
    h, w = rgb.shape[:2]
    small = cv2.resize(rgb, (w // scale, h // scale), interpolation=cv2.INTER_AREA)
    d = None if depth is None else np.ascontiguousarray(depth[scale // 2::scale, scale // 2::scale][: h // scale, : w // scale])
    return small, d


def augmentation_transform(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The reference's train augmentation as a 4x4 ``aug`` with p_aug = aug p: a rotation about the
    cloud centroid (axis from phi ~ U[0, 2 pi), theta ~ U[0, pi]; angle ~ U[0, 0.1 pi / sqrt 3)) and a
    translation ~ N(0, (0.1 / sqrt 3)^2 I)."""
    phi, theta = rng.uniform(0, 2 * np.pi), rng.uniform(0, np.pi)
    axis = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    angle = rng.uniform(0, 0.1 * np.pi / np.sqrt(3))
    rot = Rotation.from_rotvec(axis * angle).as_matrix()
    centre = np.asarray(points, np.float64).mean(0)
    t = rng.normal(0.0, 0.1 / np.sqrt(3), 3)
    aug = np.eye(4)
    aug[:3, :3] = rot
    aug[:3, 3] = centre - rot @ centre + t
    return aug


def photometric_jitter(rgb: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """Training-time photometric augmentation of an (H, W, 3) uint8 image (not in the reference).

    The usual colour jitter of learned matchers, drawn per sample, ranges scaled by ``strength``
    (1 = the ranges below): per-channel gain U(1 - 0.05 s, 1 + 0.05 s) (white balance; it moves
    the gray conversion), contrast about the image mean U(1 - 0.25 s, 1 + 0.25 s), brightness
    U(-0.1 s, 0.1 s) (of the [0, 1] range), gamma exp(U(-0.25 s, 0.25 s)) and Gaussian sensor noise
    with sigma U(0, 0.01 s). Geometry is untouched, so every ground truth stays valid. The gray
    image is mean-subtracted later, so brightness acts through the clipping and the gamma.
    """
    if strength <= 0:
        return rgb
    s = float(strength)
    x = np.asarray(rgb, np.float32) / 255.0
    x = x * rng.uniform(1 - 0.05 * s, 1 + 0.05 * s, 3).astype(np.float32)
    mean = float(x.mean())
    x = (x - mean) * rng.uniform(1 - 0.25 * s, 1 + 0.25 * s) + mean + rng.uniform(-0.1 * s, 0.1 * s)
    x = np.clip(x, 0.0, 1.0) ** np.float32(np.exp(rng.uniform(-0.25 * s, 0.25 * s)))
    x = x + rng.normal(0.0, rng.uniform(0, 0.01 * s), x.shape).astype(np.float32)
    return np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)


def view_jitter(rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics, cam_from_cloud: np.ndarray,
                rng: np.random.Generator, rotate_deg: float = 0.0, zoom: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray, Intrinsics, np.ndarray]:
    """Geometric augmentation of the query view (not in the reference; off by default).

    The camera turns about its optical axis by U(-rotate_deg, rotate_deg) degrees and zooms by
    U(1, 1 + zoom) (focal lengths scaled, principal point kept: a centred crop). The colour
    (bilinear) and depth (nearest) images are warped by the homography K' R K^-1, which is exact
    for a pinhole camera (depth values are unchanged: the rotation keeps z); the ground truth
    becomes R cam_from_cloud with intrinsics K'. Pixels from outside the original frame are black
    with depth 0 (no ground truth). No draw when both are 0.

    Args:
        rgb: (H, W, 3) uint8. depth: (H, W) metres, 0 invalid. cam_from_cloud: (4, 4).
    Returns:
        (rgb, depth, intrinsics, cam_from_cloud) of the new view, same sizes.
    """
    if rotate_deg == 0 and zoom == 0:
        return rgb, depth, intrinsics, cam_from_cloud
    theta = np.deg2rad(rng.uniform(-rotate_deg, rotate_deg))
    s = rng.uniform(1.0, 1.0 + zoom)
    c, si = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
    k = intrinsics.matrix
    k_new = k.copy()
    k_new[0, 0] *= s
    k_new[1, 1] *= s
    warp = k_new @ rot @ np.linalg.inv(k)
    h, w = depth.shape
    out_rgb = cv2.warpPerspective(rgb, warp, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    out_depth = cv2.warpPerspective(np.asarray(depth, np.float32), warp, (w, h), flags=cv2.INTER_NEAREST,
                                    borderMode=cv2.BORDER_CONSTANT)
    t = np.eye(4)
    t[:3, :3] = rot
    intr = Intrinsics(k_new[0, 0], k_new[1, 1], intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height)
    return out_rgb, out_depth, intr, t @ np.asarray(cam_from_cloud, np.float64)


def augment(points: np.ndarray, cam_from_cloud: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Augmented points (N, 3) float32 and the updated ground truth T_gt aug^-1, then uniform noise
    U(-2.5 mm, 2.5 mm) per coordinate (docs/protocol.md section 3)."""
    aug = augmentation_transform(points, rng)
    pts = transform_points(aug, np.asarray(points, np.float64))
    pts = pts + rng.uniform(-0.0025, 0.0025, pts.shape)
    return pts.astype(np.float32), np.asarray(cam_from_cloud, np.float64) @ invert_rigid(aug)


def image_node_masks(depth: np.ndarray, grid_hw: tuple[int, int], num_levels: int = 3, stride: int = 2) -> np.ndarray:
    """(total image nodes,) bool: a patch is valid when one of its stride-sampled pixels has depth."""
    h, w = depth.shape
    gh, gw = grid_hw
    ok = depth[::stride, ::stride] > 0
    rows = np.arange(0, h, stride)[:, None]
    cols = np.arange(0, w, stride)[None, :]
    out = []
    for lvl in range(num_levels):
        s = 2 ** lvl
        ph, pw = h // gh * s, w // gw * s
        patch = (rows // ph) * (gw // s) + cols // pw
        out.append(np.bincount(patch[ok], minlength=(gh // s) * (gw // s)) > 0)
    return np.concatenate(out)


@dataclass
class MATRInput:
    """One pair, ready for :meth:`MATR.encode` and the matching/loss functions (numpy; ``to_torch``).

    Attributes:
        image: (h, w) float32 mean-subtracted gray at model resolution.
        depth: (h, w) float32 metres at model resolution (zeros when the depth is not given).
        intrinsics: model-resolution intrinsics. scale: the integer down-scaling s.
        points, neighbors, subsampling, upsampling: the graph pyramid (see .pyramid).
        img_node_mask: (Ni,) bool. pcd_node_mask: (Nc,) bool. pcd_knn_indices / pcd_knn_mask: (Nc, K).
        gt: training ground truth (empty at inference): ``cam_from_cloud`` (4, 4), ``img_corr_rc``
            (M, 2) and ``pcd_corr`` (M,) pixel-point pairs, ``img_points`` (h*w, 3) back-projected
            pixels (zeros without depth), ``pcd_pixels`` (N, 2) (row, col) projections of the
            points, and the patch pairs ``node_img``, ``node_pcd``, ``node_img_overlap``,
            ``node_pcd_overlap``.
    """

    image: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    scale: int
    points: list
    neighbors: list
    subsampling: list
    upsampling: list
    img_node_mask: np.ndarray
    pcd_node_mask: np.ndarray
    pcd_knn_indices: np.ndarray
    pcd_knn_mask: np.ndarray
    gt: dict = field(default_factory=dict)

    def to_torch(self, device="cpu") -> dict:
        def t(x):
            return torch.as_tensor(np.ascontiguousarray(x)).to(device)

        out = {"image": t(self.image), "feats": torch.ones(len(self.points[0]), 1, device=device),
               "points": [t(p) for p in self.points], "neighbors": [t(n) for n in self.neighbors],
               "subsampling": [t(s) for s in self.subsampling], "upsampling": [t(u) for u in self.upsampling],
               "img_node_mask": t(self.img_node_mask), "pcd_node_mask": t(self.pcd_node_mask),
               "pcd_knn_indices": t(self.pcd_knn_indices), "pcd_knn_mask": t(self.pcd_knn_mask)}
        out["gt"] = {k: t(v) for k, v in self.gt.items()}
        return out


@dataclass(frozen=True)
class InputConfig:
    """What the data pipeline needs to know about a model preset (MATRConfig.input_config())."""

    image_hw: tuple = (480, 640)
    grid_hw: tuple = (24, 32)
    num_levels: int = 3
    patch_stride: int = 2
    patch_points: int = 128
    patch_min_points: int = 5
    num_stages: int = 4
    base_voxel_m: float = 0.025
    base_radius_m: float = 0.0625
    gt_radius_3d_m: float = 0.0375
    gt_radius_2d_px: float = 8.0        # at 480x640, divided by the scale


def model_scale(image_shape: tuple, cfg: InputConfig) -> int:
    h, w = image_shape[:2]
    s = h // cfg.image_hw[0]
    if s < 1 or h != s * cfg.image_hw[0] or w != s * cfg.image_hw[1]:
        raise ValueError(f"image {h}x{w} is not an integer multiple of the model size {cfg.image_hw[0]}x{cfg.image_hw[1]}")
    return s


def build_input(rgb: np.ndarray, points: np.ndarray, intrinsics: Intrinsics, cfg: InputConfig,
                neighbor_limits: list[int], depth: np.ndarray | None = None,
                cam_from_cloud: np.ndarray | None = None, rng: np.random.Generator | None = None) -> MATRInput:
    """Build the model input of one pair.

    Args:
        rgb: (H, W, 3) uint8 at full resolution. points: (N, 3) float32 cloud frame (metres).
        depth: (H, W) metres (0 invalid) or None (all image patches valid, no ground truth).
        cam_from_cloud: ground truth; with it the training targets are computed.
        rng: when given (training), the cloud is augmented first and the ground truth updated.
    """
    pts = np.asarray(points, np.float32)
    if len(pts) == 0:
        raise ValueError("empty point cloud")
    s = model_scale(rgb.shape, cfg)
    small, d = downscale(rgb, depth, s)
    intr = scaled_intrinsics(intrinsics, s)
    if cam_from_cloud is not None and rng is not None:
        pts, cam_from_cloud = augment(pts, cam_from_cloud, rng)
    levels = subsample_levels(pts, cfg.num_stages, cfg.base_voxel_m)
    pyr = build_pyramid(pts, neighbor_limits, cfg.num_stages, cfg.base_voxel_m, cfg.base_radius_m, levels=levels)
    pp = point_patches(pts, levels[-1], cfg.patch_points, cfg.patch_min_points)
    h, w = small.shape[:2]
    d = np.zeros((h, w), np.float32) if d is None else d.astype(np.float32)
    img_mask = image_node_masks(d, cfg.grid_hw, cfg.num_levels, cfg.patch_stride) if depth is not None else \
        np.ones(sum((cfg.grid_hw[0] >> i) * (cfg.grid_hw[1] >> i) for i in range(cfg.num_levels)), bool)
    out = MATRInput(gray_image(small), d, intr, s, pyr.points, pyr.neighbors, pyr.subsampling, pyr.upsampling,
                    img_mask, pp.mask, pp.knn_indices, pp.knn_mask)
    if cam_from_cloud is not None and depth is not None:
        out.gt = training_targets(d, pts, levels[-1], intr, cam_from_cloud, cfg, s)
    return out


def training_targets(depth: np.ndarray, points: np.ndarray, nodes: np.ndarray, intr: Intrinsics,
                     cam_from_cloud: np.ndarray, cfg: InputConfig, scale: int) -> dict:
    """Pixel-point and patch-level ground truth at model resolution (docs/protocol.md section 4)."""
    r2d = cfg.gt_radius_2d_px / scale
    rc, idx = pixel_point_mutual(depth, points, intr, cam_from_cloud, radius_2d_px=r2d, radius_3d_m=cfg.gt_radius_3d_m)
    h, w = depth.shape
    img_points = np.zeros((h * w, 3), np.float32)
    pts_cam, pix = backproject_depth(depth, intr)
    img_points[pix[:, 0] * w + pix[:, 1]] = pts_cam
    cam = transform_points(cam_from_cloud, np.asarray(points, np.float64))
    z = np.maximum(cam[:, 2], 1e-8)   # the reference's render(): clamp, no rounding, (row, col)
    pcd_pixels = np.stack([intr.fy * cam[:, 1] / z + intr.cy, intr.fx * cam[:, 0] / z + intr.cx], 1)
    gt = patch_ground_truth(depth, points, nodes, intr, cam_from_cloud, cfg.grid_hw, cfg.num_levels,
                            cfg.patch_stride, cfg.patch_points, cfg.patch_min_points, cfg.gt_radius_3d_m, r2d)
    return {"cam_from_cloud": np.asarray(cam_from_cloud, np.float32), "intrinsics": intr.matrix.astype(np.float32),
            "img_corr_rc": rc, "pcd_corr": idx,
            "img_points": img_points, "pcd_pixels": pcd_pixels.astype(np.float32),
            "node_img": gt["img_node"], "node_pcd": gt["pcd_node"],
            "node_img_overlap": gt["img_overlap"].astype(np.float32),
            "node_pcd_overlap": gt["pcd_overlap"].astype(np.float32)}
