"""Patch-level ground truth (docs/protocol.md section 4; the matr-reference fixture README 4.5-4.7).

Image patches: three levels on a coarse grid (24x32 over 480x640 by default: 20x20 px patches,
then 40x40, then 80x80, i.e. 768 + 192 + 48 = 1008 nodes with global indices level by level);
every patch samples its pixels with stride 2 (100 / 400 / 1600 pixels). Point patches: each cloud
point goes to its nearest coarsest-level node, a node keeps up to 128 of its own points (nearest
first) and is valid when it has more than 5 points. A patch pair is a ground-truth pair when both
overlap ratios are > 0, a pixel (point) overlapping when its exact 3D nearest neighbour in the
other patch is closer than 3.75 cm and the two are closer than 8 px in the image.

Shared by evaluation (PIR) and training (coarse supervision), so it lives in the harness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .geometry import project_points, transform_points, unproject_pixels
from .subsample import subsample_levels
from .types import Intrinsics


def point_nodes(points: np.ndarray, base_voxel_m: float = 0.025, num_stages: int = 4) -> list[np.ndarray]:
    """The KPConv pyramid's point levels (see :mod:`i2pbench.subsample`); the last is the coarse node set."""
    return subsample_levels(points, num_stages, base_voxel_m)


@dataclass
class PointPatches:
    """Point-side patches.

    Attributes:
        point_to_node: (N,) int64 nearest node of every point.
        sizes: (Nn,) int64 points per node.
        mask: (Nn,) bool, size > ``min_points``.
        knn_indices: (Nn, K) int64 own points nearest to the node first, padding = N.
        knn_mask: (Nn, K) bool.
    """

    point_to_node: np.ndarray
    sizes: np.ndarray
    mask: np.ndarray
    knn_indices: np.ndarray
    knn_mask: np.ndarray


def point_patches(points: np.ndarray, nodes: np.ndarray, num_points_in_patch: int = 128,
                  min_points: int = 5) -> PointPatches:
    # the reference's float32 expansion |x|^2 - 2 x.y + |y|^2 (clamped at 0): with it the node of
    # every point and the order of the kept points are exactly the reference's (exact distances
    # move the fixture's two boundary points to the other node and reorder 37 patches)
    p = np.asarray(points, np.float32)
    n = len(p)
    nodes = np.asarray(nodes, np.float32)
    if len(nodes) == 0:
        raise ValueError("no point nodes")
    p2n = np.empty(n, np.int64)
    d = np.empty(n, np.float32)
    yy = (nodes * nodes).sum(1)[None]
    for s in range(0, n, 8192):
        x = p[s:s + 8192]
        dist = np.maximum((x * x).sum(1)[:, None] - 2 * x @ nodes.T + yy, 0)
        p2n[s:s + 8192] = dist.argmin(1)
        d[s:s + 8192] = dist[np.arange(len(x)), p2n[s:s + 8192]]
    sizes = np.bincount(p2n, minlength=len(nodes)).astype(np.int64)
    knn = np.full((len(nodes), num_points_in_patch), n, np.int64)
    order = np.lexsort((d, p2n))  # by node, then by distance to it
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    for node in np.flatnonzero(sizes):
        own = order[starts[node]:starts[node] + min(sizes[node], num_points_in_patch)]
        knn[node, :len(own)] = own
    return PointPatches(p2n.astype(np.int64), sizes, sizes > min_points, knn, knn != n)


def _nearest_per_group(query: np.ndarray, support: np.ndarray, dist: np.ndarray, group: np.ndarray):
    """For flattened (query, support, distance, group) neighbour pairs, keep the nearest support
    of every (query, group); among equal distances the pair listed first. Returns the kept
    (query, support, group) arrays in ascending (query, group) order.

    One integer sort by (query, group) and two segment minima (the distance, then the first index
    at it) instead of sorting by distance and again by key: same answer, about 3x less time on
    the ~0.8 M pairs of a 7-Scenes image.
    """
    if not len(query):
        return query, support, group
    key = query * (int(group.max()) + 1) + group
    order = np.argsort(key)   # not stable: ties are broken by the index minimum below
    sorted_key = key[order]
    starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
    d = dist[order]
    segment = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(key)]))
    at_min = d == np.minimum.reduceat(d, starts)[segment]
    sel = np.minimum.reduceat(np.where(at_min, order, len(key)), starts)
    return query[sel], support[sel], group[sel]


def _ball_pairs(tree: cKDTree, queries: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All (query, support, distance) with distance < radius, flattened (one C call, no Python loop)."""
    pairs = cKDTree(queries).sparse_distance_matrix(tree, radius, output_type="ndarray")
    keep = pairs["v"] < radius
    return pairs["i"][keep].astype(np.int64), pairs["j"][keep].astype(np.int64), pairs["v"][keep]


def patch_ground_truth(
    depth_m: np.ndarray, points: np.ndarray, nodes: np.ndarray, intrinsics: Intrinsics, cam_from_cloud: np.ndarray,
    grid_hw: tuple[int, int] = (24, 32), num_levels: int = 3, stride: int = 2, num_points_in_patch: int = 128,
    min_points: int = 5, radius_3d_m: float = 0.0375, radius_2d_px: float = 8.0,
) -> dict[str, np.ndarray]:
    """Ground-truth (image patch, point patch) pairs with their overlaps.

    Computed sparsely rather than patch pair by patch pair: the stride-sampled pixels of a level-l
    patch are exactly the union of its level-(l-1) children, and any pixel-point pair closer than
    ``radius_3d_m`` is found by one ball query, so the exact 1-NN of a pixel inside a point patch
    (and of a point inside an image patch) is the nearest ball neighbour of that patch when it is
    within the radius, and no overlap otherwise. The reference's bounding-sphere candidate test is
    implied (two patches with a pixel-point pair closer than the radius always pass it).

    Args:
        depth_m: (H, W) depth, 0 = invalid. points: (N, 3) cloud frame. nodes: (Nn, 3) coarse nodes (cloud frame).

    Returns:
        dict with ``img_node`` (G,) global image node index, ``pcd_node`` (G,), ``img_overlap``,
        ``pcd_overlap`` (G,) float, ``level`` (G,), plus ``img_node_mask`` (total image nodes,),
        ``pcd_node_mask`` (Nn,), ``point_to_node`` (N,) and ``pcd_node_sizes`` (Nn,).
        Order: row-major over (image node, point node) per level, levels 0, 1, 2.
    """
    h, w = depth_m.shape
    gh, gw = grid_hw
    top = 2 ** (num_levels - 1)
    if h % gh or w % gw or gh % top or gw % top:
        raise ValueError(f"image {h}x{w} with grid {gh}x{gw} does not give {num_levels} whole patch levels")
    ph, pw = h // gh, w // gw
    pp = point_patches(points, nodes, num_points_in_patch, min_points)
    n_nodes = len(nodes)
    member = np.full(len(points), -1, np.int64)
    member[pp.knn_indices[pp.knn_mask]] = np.nonzero(pp.knn_mask)[0]   # a point is kept by its own node only
    cam = transform_points(cam_from_cloud, np.asarray(points, np.float64))
    # (row, col); only points within radius_3d_m of a valid pixel's 3D point are compared, none behind the camera
    cam_hw = project_points(cam, intrinsics)[0][:, ::-1]
    # the stride-sampled pixels of every patch at every level form one global grid
    rows, cols = np.meshgrid(np.arange(0, h, stride), np.arange(0, w, stride), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    zz = depth_m[rows, cols].astype(np.float64)
    ok = zz > 0
    rows, cols, zz = rows[ok], cols[ok], zz[ok]
    pix_pts = unproject_pixels(cols, rows, zz, intrinsics)
    pix_hw = np.stack([rows, cols], 1).astype(np.float64)
    mem_idx = np.flatnonzero(member >= 0)

    def patch_of(lvl: int) -> tuple[np.ndarray, int, int]:
        s = 2 ** lvl
        n_cols = gw // s
        return (rows // (ph * s)) * n_cols + cols // (pw * s), (gh // s) * n_cols, n_cols

    # every (pixel, member point) pair closer than the radius, found once: the pixel side and the
    # point side below read the same pairs from either end
    pix_i, pt_j, pair_d = _ball_pairs(cKDTree(cam[mem_idx]), pix_pts, radius_3d_m) if len(mem_idx) and len(pix_pts) \
        else (np.zeros(0, np.int64),) * 3
    pt_j = mem_idx[pt_j] if len(pt_j) else pt_j.astype(np.int64)
    # pixel side: nearest member point of each point patch within the radius (same for all levels)
    qi, sj, gb = _nearest_per_group(pix_i, pt_j, pair_d, member[pt_j]) if len(pix_i) else (pix_i, pt_j, pt_j)
    img_hit = np.linalg.norm(pix_hw[qi] - cam_hw[sj], axis=1) < radius_2d_px
    qi_hit, b_hit = qi[img_hit], gb[img_hit]
    # point side: all valid pixels within the radius of each member point
    pj, si, dp = pt_j, pix_i, pair_d

    out = {k: [] for k in ("img_node", "pcd_node", "img_overlap", "pcd_overlap", "level")}
    img_masks, offset = [], 0
    n_valid_b = pp.knn_mask.sum(1)
    for lvl in range(num_levels):
        a_of_pix, n_patches, _ = patch_of(lvl)
        n_valid_a = np.bincount(a_of_pix, minlength=n_patches)
        img_masks.append(n_valid_a > 0)
        key_img = a_of_pix[qi_hit] * n_nodes + b_hit
        cnt_img = np.bincount(key_img, minlength=n_patches * n_nodes) if len(key_img) else np.zeros(n_patches * n_nodes)
        if len(pj):
            # nearest pixel of each point per patch; a parent patch's nearest is the nearest of its
            # children's, so each level reduces the previous level's (much shorter) list
            q2, s2, g2 = _nearest_per_group(pj, si, dp, a_of_pix[si])
            pj, si, dp = q2, s2, np.linalg.norm(cam[q2] - pix_pts[s2], axis=1)
            hit = np.linalg.norm(cam_hw[q2] - pix_hw[s2], axis=1) < radius_2d_px
            key_pcd = g2[hit] * n_nodes + member[q2[hit]]
            cnt_pcd = np.bincount(key_pcd, minlength=n_patches * n_nodes)
        else:
            cnt_pcd = np.zeros(n_patches * n_nodes)
        both = np.flatnonzero((cnt_img > 0) & (cnt_pcd > 0))
        a, b = both // n_nodes, both % n_nodes
        keep = (n_valid_a[a] > 0) & pp.mask[b]
        a, b, both = a[keep], b[keep], both[keep]
        out["img_node"].append(a + offset)
        out["pcd_node"].append(b)
        out["img_overlap"].append(cnt_img[both] / n_valid_a[a])
        out["pcd_overlap"].append(cnt_pcd[both] / n_valid_b[b])
        out["level"].append(np.full(len(a), lvl))
        offset += n_patches
    res = {k: np.concatenate(v) for k, v in out.items()}
    for k in ("img_node", "pcd_node", "level"):
        res[k] = res[k].astype(np.int64)
    res["img_node_mask"] = np.concatenate(img_masks)
    res["pcd_node_mask"] = pp.mask
    res["point_to_node"] = pp.point_to_node
    res["pcd_node_sizes"] = pp.sizes
    return res
