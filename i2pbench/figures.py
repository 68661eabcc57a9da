"""Figures of prepared data (matplotlib, PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .files import depth_to_metres, read_color, read_depth_raw
from .geometry import project_points, transform_points
from .types import Intrinsics


def contact_sheet(prepared: str | Path, out_png: str | Path, title: str = "", n_frames: int = 3) -> Path:
    """A few images with their depth, and one fragment projected into a paired image.

    Args:
        prepared: a folder written by :func:`i2pbench.prepare.prepare`.
        out_png: where to write the figure.
        n_frames: how many image/depth columns to show (spread over the pairs).

    Returns:
        the PNG path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .manifest import read_pairs

    prepared = Path(prepared)
    rows = read_pairs(prepared)
    if not rows:
        raise ValueError(f"{prepared}: no pairs to show")
    images = sorted({(r["scene"], r["sequence"], r["image_frame"]): r for r in rows}.values(),
                    key=lambda r: r["pair_id"])
    picks = [images[int(i)] for i in np.linspace(0, len(images) - 1, min(n_frames, len(images)))]
    # the pair shown with its cloud: a non-own-window pair with the median overlap when there is one
    others = [r for r in rows if r["cloud_frame"] != r["image_frame"]] or rows
    shown = sorted(others, key=lambda r: r["overlap"])[len(others) // 2]

    fig, axes = plt.subplots(2, len(picks) + 1, figsize=(4.2 * (len(picks) + 1), 6.6))
    axes = np.atleast_2d(axes)
    for col, r in enumerate(picks):
        axes[0, col].imshow(read_color(prepared / r["image_file"]))
        axes[0, col].set_title(f"{r['scene']}/{r['sequence']} frame {r['image_frame']}", fontsize=9)
        d = depth_to_metres(read_depth_raw(prepared / r["depth_file"]))
        im = axes[1, col].imshow(np.where(d > 0, d, np.nan), cmap="turbo", vmin=0.3, vmax=max(1.0, np.percentile(d[d > 0], 99)))
        axes[1, col].set_title(f"depth (m), {100 * np.mean(d == 0):.1f}% invalid", fontsize=9)
        fig.colorbar(im, ax=axes[1, col], fraction=0.035)
    # projection of one fragment into its paired image, coloured by depth
    k = Intrinsics.from_matrix(shown["intrinsics"], shown["image_size"][1], shown["image_size"][0])
    pts = np.load(prepared / shown["cloud_file"])
    cam = transform_points(shown["cloud_to_image"], pts.astype(np.float64))
    px, front = project_points(cam, k)
    inside = front & (px[:, 0] >= 0) & (px[:, 0] < k.width) & (px[:, 1] >= 0) & (px[:, 1] < k.height)
    img = read_color(prepared / shown["image_file"]).mean(axis=2)
    ax = axes[0, -1]
    ax.imshow(img, cmap="gray")
    order = np.argsort(-cam[inside, 2])
    ax.scatter(px[inside][order, 0], px[inside][order, 1], c=cam[inside, 2][order], s=0.4, cmap="turbo", alpha=0.6)
    ax.set_xlim(0, k.width)
    ax.set_ylim(k.height, 0)
    ax.set_title(f"fragment {shown['cloud_frame']} -> image {shown['image_frame']}\n"
                 f"overlap {shown['overlap']:.2f}, {len(pts)} points", fontsize=9)
    ax = axes[1, -1]
    ax.scatter(pts[:, 0], pts[:, 2], s=0.2, c=-pts[:, 1], cmap="viridis")
    ax.set_aspect("equal")
    ax.set_title("that fragment from above (x, z in m)", fontsize=9)
    for a in axes.ravel():
        if a is not ax:
            a.set_xticks([])
            a.set_yticks([])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return out_png
