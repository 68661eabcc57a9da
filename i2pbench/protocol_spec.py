"""The typed sections of a protocol card: each TOML table parsed once into a frozen dataclass.

Every default of a card lives here and nowhere else; use sites read attributes
(``protocol.pairs.overlap_threshold``), never ``dict.get`` with a restated default. A key that no
dataclass declares is refused with the closest known name, a value of the wrong type with the
type expected, a choice outside its set with the set, all naming the card and the section:
an edited key always does something or fails, it is never silently ignored.

Sections:

- ``[dataset]`` -> :class:`DatasetSpec` (format, scenes, camera, depth units)
- ``[split]`` -> :class:`SplitSpec` (rule per format, tables, frame ranges)
- ``[synthetic]`` -> :class:`SyntheticSpec` (only for cards that render the built-in benchmark)
- ``[pairs]`` -> :class:`PairRule` (fragments, query images, overlap rule)
- ``[input]`` -> :class:`InputSpec` (what matchers get, patch-level ground truth)
- ``[evaluation]`` -> :class:`EvaluationSpec` (metric thresholds, PnP-RANSAC, headline mean)
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from typing import Any

from .params import ParamError, cast_value, field_types
from .types import Intrinsics


class CardError(ValueError):
    """A protocol card that cannot be used as written (the message names the card, section and key)."""


def _help(text: str, **kw) -> Any:
    return field(metadata={"help": text}, **kw)


def _choice(where: str, name: str, value: str, allowed) -> None:
    if value not in allowed:
        raise CardError(f"{where} {name} = {value!r}: expected one of {', '.join(map(repr, allowed))}")


def _positive(where: str, **values) -> None:
    for name, v in values.items():
        if not v > 0:
            raise CardError(f"{where} {name} = {v!r}: expected a number > 0")


@dataclass(frozen=True)
class CameraSpec:
    """``dataset.intrinsics``: the pinhole camera used when a scene has no ``camera-intrinsics.txt``
    (px; 7-Scenes' published values by default). ``width`` x ``height`` is the image size every
    frame must have (prepare skips others as ``wrong_size``)."""

    fx: float = 585.0
    fy: float = 585.0
    cx: float = 320.0
    cy: float = 240.0
    width: int = 640
    height: int = 480

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height)


DATASET_FORMATS = ("7scenes", "rgbdv2", "rgbd")


@dataclass(frozen=True)
class DatasetSpec:
    """``[dataset]``: which raw layout is read and how its depth is scaled."""

    format: str = _help("raw layout: 7scenes, rgbdv2 or rgbd (free names)", default="7scenes")
    scenes: tuple[str, ...] = _help("scene folders to use; empty = every scene found", default=())
    intrinsics: CameraSpec = _help("camera when no camera-intrinsics.txt is found", default=CameraSpec())
    depth_scale: float = _help("raw depth units per metre (1000 = uint16 millimetres)", default=1000.0)
    max_depth_m: float = _help("depth beyond this is invalid (the reference sets z = 0 beyond 6 m)", default=6.0)

    def validate(self, where: str) -> None:
        _choice(where, "format", self.format, DATASET_FORMATS)
        _positive(where, depth_scale=self.depth_scale, max_depth_m=self.max_depth_m)


@dataclass(frozen=True)
class FrameRange:
    """``[[split.frame_ranges]]``: inclusive ``[first, last]`` frame numbers of one sequence per split;
    frames of the sequence outside every range are not used."""

    scene: str
    sequence: int
    train: tuple[int, int] | None = None
    val: tuple[int, int] | None = None
    test: tuple[int, int] | None = None

    def split_of(self, frame_index: int) -> str | None:
        for split in ("train", "val", "test"):
            rng = getattr(self, split)
            if rng is not None and rng[0] <= frame_index <= rng[1]:
                return split
        return None


# split rules each format knows, and the [split] keys each rule reads (besides ``rule``)
SPLIT_RULES: dict[str, dict[str, tuple[str, ...]]] = {
    "7scenes": {"official": ("val_rule", "train", "test", "frame_ranges")},
    "rgbdv2": {"scene-number": ("train", "val", "test")},
    "rgbd": {"lists": ("train", "val", "test"), "share": ("test_share", "val_share", "seed")},
}
VAL_RULES = ("last-train-sequence", "none")


@dataclass(frozen=True)
class SplitSpec:
    """``[split]``: which sequences (or frames) are train, val and test.

    ``rule`` depends on the format (:data:`SPLIT_RULES`):

    - ``official`` (7scenes): each scene's ``TrainSplit.txt`` / ``TestSplit.txt``, else the card's
      ``train`` / ``test`` tables (scene -> sequence numbers); ``val_rule`` carves validation out;
      ``frame_ranges`` override single sequences by frame number.
    - ``scene-number`` (rgbdv2): ``train`` / ``val`` / ``test`` list scene numbers.
    - ``lists`` (rgbd): ``train`` / ``val`` / ``test`` list ``"scene/sequence"`` or ``"scene"``.
    - ``share`` (rgbd): sequences shuffled with ``seed``; ``test_share`` and ``val_share`` of them.
    """

    rule: str = _help("official (7scenes), scene-number (rgbdv2), lists or share (rgbd)", default="official")
    val_rule: str = _help("official: last-train-sequence (carve val out) or none", default="none")
    train: Any = _help("official: scene = [sequence numbers]; scene-number: [scene numbers]; lists: names",
                       default=())
    val: Any = _help("scene-number: [scene numbers]; lists: names", default=())
    test: Any = _help("as train", default=())
    frame_ranges: tuple[FrameRange, ...] = _help("[[split.frame_ranges]] per-sequence frame-number overrides",
                                                 default=())
    test_share: float = _help("share: fraction of sequences that are test", default=0.2)
    val_share: float = _help("share: fraction of sequences that are val", default=0.0)
    seed: int = _help("share: shuffle seed", default=0)

    def validate(self, where: str, dataset_format: str, given: set[str]) -> None:
        rules = SPLIT_RULES.get(dataset_format, {})
        if "rule" not in given and self.rule not in rules:
            raise CardError(f"{where} needs a rule for format {dataset_format!r}: one of "
                            f"{', '.join(map(repr, rules))}")
        _choice(where, "rule", self.rule, tuple(rules))
        reads = set(rules[self.rule]) | {"rule"}
        for key in sorted(given - reads):
            value = getattr(self, key)
            if value not in ((), {}, []):   # empty tables are harmless placeholders
                raise CardError(f"{where} {key} is not read under rule = {self.rule!r} (that rule reads: "
                                f"{', '.join(sorted(reads - {'rule'}))}); remove it or change the rule")
        _choice(where, "val_rule", self.val_rule, VAL_RULES)
        if self.rule == "official":
            for split in ("train", "test"):
                table = getattr(self, split)
                if table in ((), []):   # no table: each scene's split files decide
                    continue
                if not isinstance(table, dict) or not all(
                        isinstance(v, (list, tuple)) and all(isinstance(n, int) for n in v) for v in table.values()):
                    raise CardError(f"{where} {split}: expected a table scene = [sequence numbers]")
        elif self.rule in ("scene-number", "lists"):
            kind = int if self.rule == "scene-number" else str
            for split in ("train", "val", "test"):
                v = getattr(self, split)
                if not isinstance(v, (list, tuple)) or not all(isinstance(n, kind) and not isinstance(n, bool) for n in v):
                    raise CardError(f"{where} {split}: expected a list of {'scene numbers' if kind is int else 'names'}")
        if not (0 <= self.test_share <= 1 and 0 <= self.val_share <= 1 and self.test_share + self.val_share <= 1):
            raise CardError(f"{where} test_share {self.test_share} / val_share {self.val_share}: each in [0, 1], sum <= 1")

    def frame_range(self, scene: str, sequence_number: int) -> FrameRange | None:
        """The frame-range override of one sequence, if the card has one."""
        return next((r for r in self.frame_ranges if r.scene == scene and r.sequence == sequence_number), None)


@dataclass(frozen=True)
class SyntheticSpec:
    """``[synthetic]``: the built-in procedural benchmark (``i2pbench prepare synthetic``)."""

    scenes: int = _help("rooms", default=3)
    sequences_per_scene: int = _help("sequences per room (the last is test, the one before val)", default=3)
    frames_per_sequence: int = _help("frames per sequence", default=100)
    seed: int = _help("seed of the rooms, textures and trajectories", default=0)
    misregistration: bool = _help("7-Scenes-like colour/depth offset", default=False)
    detail: float = _help("fine albedo grain on every surface, 0-1", default=0.0)
    test_scenes: int = _help("the last N rooms are test only (never seen in training)", default=0)

    def validate(self, where: str) -> None:
        # detail and test_scenes are checked by SyntheticConfig, which command-line overrides also build
        _positive(where, scenes=self.scenes, sequences_per_scene=self.sequences_per_scene,
                  frames_per_sequence=self.frames_per_sequence)


@dataclass(frozen=True)
class PairRule:
    """``[pairs]``: how fragments and image-fragment pairs are built (docs/protocol.md, "Data")."""

    fragment_frames: int = _help("consecutive valid frames fused per fragment", default=25)
    drop_partial_window: bool = _help("a trailing shorter window is dropped (and counted)", default=True)
    fusion: str = _help("backproject (reference) or tsdf (open3d VoxelBlockGrid)", default="backproject")
    fusion_pixel_stride: int = _help("back-project every k-th row/column", default=2)
    tsdf_voxel_m: float = _help("TSDF voxel (fusion = tsdf only)", default=0.0125)
    voxel_size_m: float = _help("stored fragments: voxel barycentres", default=0.025)
    image_frame: str = _help("query image of a window: its first frame (the only rule)", default="first")
    train_query_stride: int = _help("train windows: every k-th frame is a query too (0 = first only)", default=0)
    overlap_radius_m: float = _help("a pixel overlaps when a fragment point lies within this", default=0.0375)
    overlap_pixel_stride: int = _help("overlap measured on every k-th row/column", default=2)
    overlap_threshold: float = _help("pairs need at least this overlap", default=0.5)
    include_own_window: bool = _help("an image is paired with its own window's fragment too", default=True)
    same_sequence_only: bool = _help("candidate fragments: the image's sequence only (false: every sequence "
                                     "of its scene and split; they must share a world frame)", default=True)

    def validate(self, where: str) -> None:
        _choice(where, "fusion", self.fusion, ("backproject", "tsdf"))
        _choice(where, "image_frame", self.image_frame, ("first",))
        _positive(where, fragment_frames=self.fragment_frames, fusion_pixel_stride=self.fusion_pixel_stride,
                  tsdf_voxel_m=self.tsdf_voxel_m, voxel_size_m=self.voxel_size_m,
                  overlap_radius_m=self.overlap_radius_m, overlap_pixel_stride=self.overlap_pixel_stride)
        if self.train_query_stride < 0:
            raise CardError(f"{where} train_query_stride = {self.train_query_stride}: expected an integer >= 0")
        if not 0.0 <= self.overlap_threshold <= 1.0:
            raise CardError(f"{where} overlap_threshold = {self.overlap_threshold}: expected a number in [0, 1]")

    @property
    def fusion_key(self) -> dict:
        """The values a stored fragment depends on (its resume key)."""
        return {"fusion": self.fusion, "fusion_pixel_stride": self.fusion_pixel_stride,
                "tsdf_voxel_m": self.tsdf_voxel_m, "voxel_size_m": self.voxel_size_m}


@dataclass(frozen=True)
class InputSpec:
    """``[input]``: what a matcher is given, and the patch-level ground truth (PIR).

    The query depth: a plug-in that declares ``uses_query_depth`` (the teacher, which masks image
    patches without depth as the reference does) always gets it; ``depth_to_matcher = true`` gives
    it to every plug-in. run.json records ``query_depth`` per run and the report marks such rows.
    """

    max_points_train: int = _help("random subset of a training cloud (0 = all)", default=30000)
    max_points_test: int = _help("seeded random subset of an evaluated cloud (0 = all)", default=0)
    image_size: tuple[int, int] | None = _help("[height, width]; must equal the camera's (documentation only)",
                                               default=None)
    depth_to_matcher: bool = _help("give the query depth to every matcher, not only to those declaring "
                                   "uses_query_depth", default=False)
    patch_grid: tuple[int, int] = _help("coarse image grid (rows, columns)", default=(24, 32))
    patch_levels: int = _help("image patch pyramid levels", default=3)
    patch_pixel_stride: int = _help("pixels sampled per patch", default=2)
    patch_points: int = _help("points kept per point patch", default=128)
    patch_min_points: int = _help("a point patch needs more than this many points", default=5)
    node_base_voxel_m: float = _help("point nodes: grid subsampling base voxel", default=0.025)
    node_stages: int = _help("point node stages", default=4)

    def validate(self, where: str, camera: CameraSpec) -> None:
        if self.max_points_train < 0 or self.max_points_test < 0:
            raise CardError(f"{where} max_points_train / max_points_test: expected integers >= 0 (0 = all)")
        if self.image_size is not None and tuple(self.image_size) != (camera.height, camera.width):
            raise CardError(f"{where} image_size = {list(self.image_size)} disagrees with the camera "
                            f"([dataset] intrinsics {camera.width}x{camera.height}): images are not resized, "
                            "so the size is the camera's; fix one of them")
        _positive(where, patch_levels=self.patch_levels, patch_pixel_stride=self.patch_pixel_stride,
                  patch_points=self.patch_points, node_base_voxel_m=self.node_base_voxel_m,
                  node_stages=self.node_stages)


AGGREGATES = ("mean-over-scenes", "mean-over-pairs")


@dataclass(frozen=True)
class EvaluationSpec:
    """``[evaluation]``: metric thresholds, PnP-RANSAC settings and the headline mean."""

    inlier_threshold_m: float = _help("a correspondence is an inlier below this 3D error", default=0.05)
    fmr_threshold: float = _help("a pair is matched when IR >= this", default=0.1)
    rmse_threshold_m: float = _help("a pair is registered when the RMSE is below this", default=0.1)
    pnp_reprojection_px: float = _help("RANSAC reprojection threshold", default=8.0)
    pnp_max_iterations: int = _help("RANSAC iterations", default=50000)
    pnp_confidence: float = _help("RANSAC confidence", default=0.99)
    aggregate: str = _help("headline mean of the tables: mean-over-scenes (published) or mean-over-pairs",
                           default="mean-over-scenes")

    def validate(self, where: str) -> None:
        _choice(where, "aggregate", self.aggregate, AGGREGATES)
        _positive(where, inlier_threshold_m=self.inlier_threshold_m, rmse_threshold_m=self.rmse_threshold_m,
                  pnp_reprojection_px=self.pnp_reprojection_px, pnp_max_iterations=self.pnp_max_iterations)
        if not 0 < self.pnp_confidence < 1:
            raise CardError(f"{where} pnp_confidence = {self.pnp_confidence}: expected a number in (0, 1)")

    @property
    def summary_key(self) -> str:
        """The key of the headline mean in an evaluation's summary.json."""
        return self.aggregate.replace("-", "_")


SECTIONS: dict[str, type] = {"dataset": DatasetSpec, "split": SplitSpec, "synthetic": SyntheticSpec,
                             "pairs": PairRule, "input": InputSpec, "evaluation": EvaluationSpec}
TOP_LEVEL = ("name", "version", "description")


def _unknown(where: str, key: str, known) -> CardError:
    close = difflib.get_close_matches(key, list(known), n=2, cutoff=0.6)
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    return CardError(f"{where} has no key {key!r}{hint} (known: {', '.join(sorted(known))})")


def parse_table(cls, table: Any, where: str):
    """One TOML table as dataclass ``cls``: unknown keys refused, values cast to the declared types."""
    if not isinstance(table, dict):
        raise CardError(f"{where}: expected a table, got {type(table).__name__}")
    kinds = field_types(cls)
    values = {}
    for key, raw in table.items():
        if key not in kinds:
            raise _unknown(where, key, kinds)
        tp = kinds[key]
        try:
            if tp is CameraSpec:
                values[key] = parse_table(CameraSpec, raw, f"{where} {key}")
            elif key == "frame_ranges":
                if not isinstance(raw, list):
                    raise CardError(f"{where} frame_ranges: expected [[split.frame_ranges]] tables")
                values[key] = tuple(parse_table(FrameRange, r, f"{where} frame_ranges[{i}]") for i, r in enumerate(raw))
            else:
                values[key] = cast_value(tp, raw, key, prefix=f"{where} ")
        except ParamError as exc:
            raise CardError(str(exc)) from None
    try:
        return cls(**values)
    except TypeError as exc:   # a required field is missing
        raise CardError(f"{where}: {exc}") from None


def parse_card(data: dict, source: str) -> dict[str, Any]:
    """Every section of a card (a parsed TOML document) as its dataclass, validated.

    Args:
        data: the TOML document.
        source: the card's name or file, for messages.

    Returns:
        section name -> spec (``synthetic`` is None when the card has no such table).

    Raises:
        CardError: an unknown section or key (with the closest known name), a wrong type or value.
    """
    for key in data:
        if key not in SECTIONS and key not in TOP_LEVEL:
            raise _unknown(f"protocol card {source}:", key, (*TOP_LEVEL, *SECTIONS))
    specs: dict[str, Any] = {}
    for name, cls in SECTIONS.items():
        if name == "synthetic" and name not in data:
            specs[name] = None
            continue
        specs[name] = parse_table(cls, data.get(name, {}), f"protocol card {source} [{name}]")
    where = lambda name: f"protocol card {source} [{name}]"  # noqa: E731
    specs["dataset"].validate(where("dataset"))
    specs["split"].validate(where("split"), specs["dataset"].format, set(data.get("split", {})))
    if specs["synthetic"] is not None:
        specs["synthetic"].validate(where("synthetic"))
    specs["pairs"].validate(where("pairs"))
    specs["input"].validate(where("input"), specs["dataset"].intrinsics)
    specs["evaluation"].validate(where("evaluation"))
    return specs


def describe_card() -> dict[str, list[dict]]:
    """Every section's keys with type, default and help (for docs and ``i2pbench protocols --keys``)."""
    from .params import describe

    return {name: describe(cls) for name, cls in SECTIONS.items()}


__all__ = ["CardError", "CameraSpec", "DatasetSpec", "FrameRange", "SplitSpec", "SyntheticSpec", "PairRule",
           "InputSpec", "EvaluationSpec", "parse_card", "describe_card"]
