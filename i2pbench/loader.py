"""Load prepared pairs as (Pair, Target), with the protocol's point subsampling and occlusion."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .files import depth_to_metres, read_color, read_depth_raw
from .manifest import read_pairs
from .protocol import Protocol, load_protocol
from .types import Intrinsics, Pair, Target

OCCLUSION_RADIUS_M = 0.15  # docs/teamatch.md: delete all points within 15 cm of a random point


def stable_seed(*parts) -> int:
    """A 31-bit integer from the text of ``parts`` (the same on every machine and run)."""
    return int.from_bytes(hashlib.sha256("/".join(map(str, parts)).encode()).digest()[:4], "little") >> 1


def random_subset(points: np.ndarray, max_points: int, rng: np.random.Generator | int) -> np.ndarray:
    """``max_points`` points drawn without replacement (original order kept); all when there are no
    more than that or ``max_points`` is 0. ``rng``: a Generator or a seed."""
    if not max_points or len(points) <= max_points:
        return points
    rng = np.random.default_rng(rng) if isinstance(rng, (int, np.integer)) else rng
    return points[np.sort(rng.choice(len(points), max_points, replace=False))]


def occlude(points: np.ndarray, ratio: float, seed: int, radius_m: float = OCCLUSION_RADIUS_M) -> np.ndarray:
    """Remove local structure: repeatedly delete every point within ``radius_m`` of a random
    remaining point until at least ``ratio`` of the points are gone (docs/teamatch.md).

    Args:
        points: (N, 3) cloud.
        ratio: fraction in [0, 1) to remove.
        seed: per-pair seed.

    Returns:
        (M, 3) remaining points, in their original order, M <= (1 - ratio) N.
    """
    if ratio <= 0 or len(points) == 0:
        return points
    if ratio >= 1:
        raise ValueError("occlusion ratio must be < 1")
    rng = np.random.default_rng(seed)
    tree = cKDTree(points)
    keep = np.ones(len(points), bool)
    target = int(np.ceil(ratio * len(points)))
    removed = 0
    while removed < target:
        centre = rng.choice(np.flatnonzero(keep))
        idx = np.asarray(tree.query_ball_point(points[centre], radius_m), dtype=np.int64)
        idx = idx[keep[idx]]
        keep[idx] = False
        removed += len(idx)
    return points[keep]


class PairInputError(ValueError):
    """A prepared file that does not agree with its manifest row (the message names the file)."""


class PreparedPairs:
    """The pairs of one split of a prepared folder.

    Args:
        folder: a folder written by ``i2pbench prepare``.
        split: ``train``, ``val`` or ``test``.
        occlusion: occlusion ratio applied to the clouds (0 = none); the ground truth is unchanged.
        protocol: the card (default: the folder's own ``protocol.toml``).
        depth_to_matcher: give ``Pair.depth`` (default: the card's ``input.depth_to_matcher``).
    """

    def __init__(self, folder: str | Path, split: str = "test", occlusion: float = 0.0,
                 protocol: Protocol | None = None, depth_to_matcher: bool | None = None):
        self.folder = Path(folder)
        if not (self.folder / "pairs.jsonl").is_file():
            raise FileNotFoundError(f"{self.folder}: no pairs.jsonl (run `i2pbench prepare` first)")
        self.protocol = protocol or load_protocol(self.folder / "protocol.toml")
        self.split = split
        self.occlusion = float(occlusion)
        self.rows = [r for r in read_pairs(self.folder) if r["split"] == split]
        inp = self.protocol.input
        self.max_points = inp.max_points_train if split == "train" else inp.max_points_test
        self.depth_to_matcher = inp.depth_to_matcher if depth_to_matcher is None else depth_to_matcher

    def __len__(self) -> int:
        return len(self.rows)

    def missing_files(self) -> list[str]:
        """Files the split's rows name that are not on disk (e.g. a deleted fragment)."""
        names = sorted({r[k] for r in self.rows for k in ("image_file", "depth_file", "cloud_file")})
        return [n for n in names if not (self.folder / n).is_file()]

    def points(self, row: dict) -> np.ndarray:
        """The cloud as matchers get it: seeded subsample to ``max_points``, then occlusion.

        Raises:
            PairInputError: the file is not an (N, 3) array of ``num_points`` (when the row has it) points.
        """
        path = self.folder / row["cloud_file"]
        pts = np.load(path, allow_pickle=False)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise PairInputError(f"{path}: expected an (N, 3) point array, found shape {pts.shape}")
        if "num_points" in row and len(pts) != row["num_points"]:
            raise PairInputError(f"{path}: {len(pts)} points, but pairs.jsonl says num_points {row['num_points']} "
                                 f"for pair {row['pair_id']}")
        pts = pts.astype(np.float32)
        pts = random_subset(pts, self.max_points, stable_seed("subsample", row["pair_id"]))
        if self.occlusion > 0:
            pts = occlude(pts, self.occlusion, stable_seed("occlusion", row["pair_id"], self.occlusion))
        return pts

    def load(self, i: int, color: bool = True) -> tuple[Pair, Target]:
        """Pair ``i`` as a matcher sees it and its ground truth. ``color=False`` skips decoding the
        colour image (``Pair.image`` is None): evaluation scores with the depth and the cloud only.

        Raises:
            PairInputError: a colour or depth image whose size differs from the row's ``image_size``,
                or a cloud that differs from its row (see :meth:`points`).
        """
        row = self.rows[i]
        h, w = row["image_size"]
        intr = Intrinsics.from_matrix(row["intrinsics"], w, h)
        image = None
        if color:
            image = read_color(self.folder / row["image_file"])
            self._check_size(image, row, "image_file", "colour image")
        ds = self.protocol.dataset
        raw = read_depth_raw(self.folder / row["depth_file"])
        self._check_size(raw, row, "depth_file", "depth image")
        depth = depth_to_metres(raw, ds.depth_scale, ds.max_depth_m)
        pair = Pair(row["pair_id"], row["scene"], image, intr, self.points(row),
                    depth if self.depth_to_matcher else None, stable_seed("pair", row["pair_id"]))
        return pair, Target(np.asarray(row["cloud_to_image"], np.float64), depth, float(row["overlap"]))

    def _check_size(self, img: np.ndarray, row: dict, key: str, what: str) -> None:
        h, w = row["image_size"]
        if img.shape[:2] != (h, w):
            raise PairInputError(f"{self.folder / row[key]}: {what} is {img.shape[1]}x{img.shape[0]}, but pairs.jsonl "
                                 f"says image_size {w}x{h} for pair {row['pair_id']}")


def parse_mix(spec: str) -> tuple[Path, float]:
    """``FOLDER`` or ``FOLDER:WEIGHT`` (weight > 0, default 1) of a training mix."""
    folder, _, weight = spec.rpartition(":") if ":" in spec else (spec, "", "1")
    try:
        w = float(weight)
    except ValueError:
        raise ValueError(f"mix {spec!r}: the weight after ':' must be a number") from None
    if not (w > 0 and np.isfinite(w)):
        raise ValueError(f"mix {spec!r}: the weight must be > 0")
    return Path(folder), w


class MixedTrainPairs:
    """The train pairs of several prepared folders, drawn with sampling weights.

    An epoch is a list of slots: source ``i`` (``n_i`` pairs, weight ``w_i``) gets ``k_i`` slots,
    ``k_i / sum(k)`` = ``w_i / sum(w)``, with the total chosen so that every source has at least
    one slot per pair (``k_i >= n_i``); slot ``j`` of source ``i`` is its pair ``j * n_i // k_i``.
    So every pair of every source is seen each epoch, a heavier or smaller source's pairs more
    often (each repetition gets its own augmentation: sample seeds follow the step). With one
    source this is exactly its pairs in order.

    Args:
        sources: the folders' train splits (``PreparedPairs(folder, "train")``), none empty.
        weights: one per source, > 0.
    """

    def __init__(self, sources: list[PreparedPairs], weights: list[float]):
        if len(sources) != len(weights) or not sources:
            raise ValueError("one weight per source, at least one source")
        for src in sources:
            if len(src) == 0:
                raise ValueError(f"{src.folder}: no train pairs (see its summary.json)")
        self.sources, self.weights = list(sources), [float(w) for w in weights]
        total_w = sum(self.weights)
        if len(sources) == 1:
            self.slots = [len(sources[0])]
        else:
            total = max(int(np.ceil(len(s) * total_w / w)) for s, w in zip(sources, self.weights))
            self.slots = [max(len(s), int(round(total * w / total_w))) for s, w in zip(sources, self.weights)]
        self._starts = np.cumsum([0] + self.slots)

    def __len__(self) -> int:
        return int(self._starts[-1])

    def locate(self, slot: int) -> tuple[int, int]:
        """(source index, pair index within it) of an epoch slot."""
        if not 0 <= slot < len(self):
            raise IndexError(f"slot {slot} outside 0..{len(self) - 1}")
        i = int(np.searchsorted(self._starts, slot, side="right") - 1)
        return i, (slot - int(self._starts[i])) * len(self.sources[i]) // self.slots[i]

    def load(self, slot: int, color: bool = True) -> tuple[Pair, Target]:
        i, j = self.locate(slot)
        return self.sources[i].load(j, color)
