"""``register``: one image and one point cloud of the user's, any registered matcher, one pose.

The same path as a benchmark pair: the inputs become a :class:`~i2pbench.types.Pair`, the
matcher's correspondences go through the harness's PnP (:func:`i2pbench.pose.solve` with the
protocol's settings: P3P RANSAC, 8 px, 50,000 iterations, confidence 0.99), and the result is
written as ``OUT/pose.json`` plus two pictures a person would look at:

- ``OUT/correspondences.png``: the image with every correspondence, green where the estimated
  pose reprojects its 3D point within the RANSAC threshold, red elsewhere, each with a line to
  where the pose puts its point;
- ``OUT/projection.png``: the cloud projected into the image with the estimated pose (coloured by
  depth), and beside it with the ground-truth pose when one is given.

Inputs: PNG / JPEG images; clouds as PLY / PCD / XYZ / PTS (open3d) or NPY ((N, 3+) float, never
unpickled); intrinsics as a 3x3 text file or ``fx,fy,cx,cy``; optional 16-bit depth PNG (the
matchers that declare ``uses_query_depth`` need it; ``--depth-scale`` raw units per metre).
Mistakes users make are caught with a message: a cloud in millimetres, intrinsics that do not
fit the image, a depth of another size, a matcher that needs depth without one, and too few
correspondences (the pose is written as not found, never as a garbage matrix).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .files import (
    FrameError,
    atomic_write_json,
    depth_to_metres,
    file_sha256,
    parse_matrix_text,
    read_color,
    read_depth_raw,
)
from .geometry import invert_rigid, project_points, transform_points
from .metrics import correspondence_residuals_m, inlier_ratio, rotation_error_deg, translation_error_m
from .pose import MIN_CORRESPONDENCES, solve
from .report_figures import _plt
from .types import Intrinsics, Pair, Target

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts", ".npy")
MAX_INDOOR_EXTENT_M = 100.0   # an indoor scan spans metres; 100+ "metres" is almost surely mm


class RegisterError(ValueError):
    """Inputs that cannot be registered as given (the message says what to change)."""


@dataclass
class RegisterSettings:
    solver: str = "opencv"
    reprojection_px: float = 8.0
    max_iterations: int = 50000
    confidence: float = 0.99
    depth_scale: float = 1000.0
    max_depth_m: float = 6.0
    cloud_scale: float = 1.0


# ---------------------------------------------------------------------------------------------
# inputs


def read_image(path: Path) -> np.ndarray:
    try:
        return read_color(path)
    except FrameError as exc:
        raise RegisterError(f"--image {path}: {exc.reason.replace('_', ' ')}"
                            + (f" ({exc.detail})" if exc.detail else "")) from None


def read_cloud(path: Path, scale: float = 1.0) -> np.ndarray:
    """(N, 3) float32 points in metres (times ``scale``); non-finite points are dropped."""
    path = Path(path)
    if not path.is_file():
        raise RegisterError(f"--cloud {path}: no such file")
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise RegisterError(f"--cloud {path}: unknown format {suffix!r} (expected {', '.join(CLOUD_SUFFIXES)})")
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise RegisterError(f"--cloud {path}: not a readable .npy array ({exc})") from None
        if arr.ndim != 2 or arr.shape[1] < 3 or not np.issubdtype(arr.dtype, np.number):
            raise RegisterError(f"--cloud {path}: expected an (N, 3) numeric array, got {arr.dtype} {arr.shape}")
        pts = np.asarray(arr[:, :3], np.float64)
    else:
        import open3d as o3d

        pcd = o3d.io.read_point_cloud(str(path))
        pts = np.asarray(pcd.points, np.float64)
    pts = pts[np.isfinite(pts).all(1)] * float(scale)
    if len(pts) == 0:
        raise RegisterError(f"--cloud {path}: no (finite) points")
    extent = float(np.ptp(pts, axis=0).max())
    if extent > MAX_INDOOR_EXTENT_M:
        raise RegisterError(f"--cloud {path}: spans {extent:,.0f} units; in metres that is not a room. It looks like "
                            f"millimetres: pass --cloud-scale 0.001 (or convert it to metres)")
    return pts.astype(np.float32)


def read_intrinsics(spec: str, width: int, height: int) -> Intrinsics:
    """A 3x3 text file, or ``fx,fy,cx,cy``; checked against the image size."""
    path = Path(spec)
    if path.is_file():
        values = parse_matrix_text(path.read_text())
        if values.size != 9:
            raise RegisterError(f"--intrinsics {spec}: expected a 3x3 matrix, found {values.size} numbers")
        k = values.reshape(3, 3)
        fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    else:
        try:
            fx, fy, cx, cy = (float(v) for v in spec.split(","))
        except ValueError:
            raise RegisterError(f"--intrinsics {spec!r}: neither a file nor fx,fy,cx,cy") from None
    if not all(np.isfinite([fx, fy, cx, cy])) or fx <= 0 or fy <= 0:
        raise RegisterError(f"--intrinsics: fx, fy must be positive and finite, got {fx}, {fy}")
    if not (0.25 * width < cx < 0.75 * width and 0.25 * height < cy < 0.75 * height):
        raise RegisterError(f"--intrinsics: principal point ({cx:g}, {cy:g}) does not fit the {width}x{height} image "
                            "(it should lie near the centre); were they for another resolution?")
    return Intrinsics(float(fx), float(fy), float(cx), float(cy), width, height)


def read_depth(path: Path, width: int, height: int, s: RegisterSettings) -> np.ndarray:
    try:
        raw = read_depth_raw(path)
    except FrameError as exc:
        raise RegisterError(f"--depth {path}: {exc.reason.replace('_', ' ')}"
                            + (f" ({exc.detail})" if exc.detail else "")) from None
    if raw.shape != (height, width):
        raise RegisterError(f"--depth {path}: {raw.shape[1]}x{raw.shape[0]}, but the image is {width}x{height}")
    depth = depth_to_metres(raw, s.depth_scale, s.max_depth_m)
    if not (depth > 0).any():
        raise RegisterError(f"--depth {path}: no valid pixel at depth scale {s.depth_scale:g} units per metre "
                            f"(max {s.max_depth_m:g} m); is --depth-scale right?")
    return depth


def read_pose_file(path: Path) -> np.ndarray:
    values = parse_matrix_text(Path(path).read_text())
    if values.size != 16 or not np.isfinite(values).all():
        raise RegisterError(f"--gt-pose {path}: expected a finite 4x4 matrix (cam_from_cloud)")
    return values.reshape(4, 4)


# ---------------------------------------------------------------------------------------------
# the pose and its pictures


def register(image_path: Path, cloud_path: Path, intrinsics: str, matcher: str, out: Path,
             params: dict | None = None, checkpoint: str | None = None, depth_path: Path | None = None,
             gt_pose_path: Path | None = None, settings: RegisterSettings | None = None,
             device: str = "cpu") -> dict:
    """Register one image to one cloud; writes ``out/pose.json`` and the two pictures.

    Returns:
        the pose.json dict (``found``, ``cam_from_cloud`` (4x4 list or None), ``num_inliers``, ...).
    """
    from .matcher import create_matcher

    s = settings or RegisterSettings()
    params = dict(params or {})
    image = read_image(Path(image_path))
    h, w = image.shape[:2]
    intr = read_intrinsics(intrinsics, w, h)
    points = read_cloud(Path(cloud_path), s.cloud_scale)
    depth = read_depth(Path(depth_path), w, h, s) if depth_path else None
    gt = read_pose_file(gt_pose_path) if gt_pose_path else None
    m = create_matcher(matcher, **(params | ({"checkpoint": str(checkpoint)} if checkpoint else {})))
    if m.uses_ground_truth and (gt is None or depth is None):
        raise RegisterError(f"matcher {matcher!r} is an oracle: it needs --gt-pose and --depth")
    needs_depth = m.uses_query_depth and str(params.get("depth_mask", True)).lower() not in ("false", "0", "no")
    if needs_depth and depth is None:
        raise RegisterError(f"matcher {matcher!r} reads the query depth: pass --depth DEPTH.png"
                            + (" (or --param depth_mask=false to run it without)" if matcher in ("teacher", "teamatch")
                               else ""))
    m.setup(device)
    pair = Pair("register", "user", image, intr, points, depth if m.uses_query_depth else None, 0)
    target = Target(gt, depth) if gt is not None else None
    t0 = time.perf_counter()
    corr = m.match(pair, target) if m.uses_ground_truth else m.match(pair)
    match_s = time.perf_counter() - t0
    pose = solve(s.solver, corr.pixels, corr.points, intr, reprojection_px=s.reprojection_px,
                 max_iterations=s.max_iterations, confidence=s.confidence)
    found = bool(pose.success)
    reason = pose.reason
    if found and pose.num_inliers < MIN_CORRESPONDENCES:
        found, reason = False, f"only {pose.num_inliers} RANSAC inliers"
    result = {
        "found": found, "reason": reason,
        "cam_from_cloud": pose.cam_from_cloud.tolist() if found else None,
        "cloud_from_cam": invert_rigid(pose.cam_from_cloud).tolist() if found else None,
        "num_correspondences": int(len(corr)), "num_inliers": int(pose.num_inliers) if found else 0,
        "solver": {"name": s.solver, "reprojection_px": s.reprojection_px, "max_iterations": s.max_iterations,
                   "confidence": s.confidence},
        "matcher": {"name": matcher, "params": params, "checkpoint": str(checkpoint) if checkpoint else None,
                    "checkpoint_sha256": file_sha256(checkpoint) if checkpoint else None,
                    "oracle": bool(m.uses_ground_truth), "query_depth": bool(m.uses_query_depth and depth is not None),
                    "match_s": round(match_s, 3)},
        "inputs": {"image": str(image_path), "cloud": str(cloud_path), "points": int(len(points)),
                   "cloud_scale": s.cloud_scale, "intrinsics": intr.matrix.tolist(), "image_size": [h, w],
                   "depth": str(depth_path) if depth_path else None, "depth_scale": s.depth_scale},
    }
    if gt is not None:
        vs = {"ground_truth": gt.tolist()}
        if depth is not None:
            res = correspondence_residuals_m(corr.pixels, corr.points, depth, intr, gt)
            vs["inlier_ratio"] = inlier_ratio(res, 0.05)
        if found:
            vs["rre_deg"] = rotation_error_deg(gt[:3, :3], pose.cam_from_cloud[:3, :3])
            vs["rte_m"] = translation_error_m(gt[:3, 3], pose.cam_from_cloud[:3, 3])
        result["against_ground_truth"] = vs
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result["pictures"] = [str(p) for p in (
        correspondence_picture(image, intr, corr, pose.cam_from_cloud if found else None, s.reprojection_px,
                               out / "correspondences.png"),
        projection_picture(image, intr, points, pose.cam_from_cloud if found else None, gt, out / "projection.png"))]
    atomic_write_json(out / "pose.json", result)
    return result


def correspondence_picture(image, intr: Intrinsics, corr, cam_from_cloud, threshold_px: float, out_png: Path) -> Path:
    """The image with each correspondence: green if the pose reprojects its point within
    ``threshold_px``, red otherwise (all grey when no pose was found), with a line to that projection."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 6.2))
    ax.imshow(image)
    px = np.asarray(corr.pixels, np.float64).reshape(-1, 2)
    if cam_from_cloud is not None and len(px):
        proj, front = project_points(transform_points(cam_from_cloud, corr.points), intr)
        err = np.where(front, np.linalg.norm(proj - px, axis=1), np.inf)
        ok = err < threshold_px
        keep = np.flatnonzero(front & (err < 60))
        sel = keep[:: max(1, len(keep) // 400)]
        ax.plot(np.stack([px[sel, 0], proj[sel, 0]]), np.stack([px[sel, 1], proj[sel, 1]]), "-", color="w",
                lw=0.4, alpha=0.6)
        ax.scatter(px[~ok, 0], px[~ok, 1], s=3, c="red", label=f"outliers ({int((~ok).sum())})")
        ax.scatter(px[ok, 0], px[ok, 1], s=3, c="lime", label=f"inliers < {threshold_px:g} px ({int(ok.sum())})")
        ax.legend(loc="lower right", fontsize=8)
        title = f"{len(px)} correspondences, {int(ok.sum())} consistent with the estimated pose"
    else:
        ax.scatter(px[:, 0], px[:, 1], s=3, c="0.7")
        title = f"{len(px)} correspondences; no pose found"
    ax.set_title(title, fontsize=10)
    _frame(ax, intr)
    return _save(plt, fig, out_png)


def _frame(ax, intr: Intrinsics) -> None:
    """Image axes: the image's pixel extent, y down, no ticks."""
    ax.set_xlim(0, intr.width)
    ax.set_ylim(intr.height, 0)
    ax.axis("off")


def _save(plt, fig, out_png: Path) -> Path:
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return out_png


def projection_picture(image, intr: Intrinsics, points, cam_from_cloud, gt, out_png: Path) -> Path:
    """The cloud projected into the image with the estimated pose (and the ground truth)."""
    plt = _plt()
    poses = [("estimated pose", cam_from_cloud)] + ([("ground-truth pose", gt)] if gt is not None else [])
    fig, axes = plt.subplots(1, len(poses), figsize=(7.5 * len(poses), 6.0), squeeze=False)
    rng = np.random.default_rng(0)
    sub = points[rng.choice(len(points), min(len(points), 20000), replace=False)]
    for ax, (name, t) in zip(axes[0], poses):
        ax.imshow(image)
        if t is None:
            ax.set_title(f"{name}: not found", fontsize=10)
        else:
            cam = transform_points(t, sub)
            px, front = project_points(cam, intr)
            inside = front & (px[:, 0] >= 0) & (px[:, 0] < intr.width) & (px[:, 1] >= 0) & (px[:, 1] < intr.height)
            ax.scatter(px[inside, 0], px[inside, 1], s=0.6, c=cam[inside, 2], cmap="turbo", alpha=0.5)
            ax.set_title(f"{name}: {int(inside.sum())} of {len(sub)} points in view (colour = depth)", fontsize=10)
        _frame(ax, intr)
    return _save(plt, fig, out_png)
