"""The built-in synthetic benchmark: procedural rooms rendered into the 7-Scenes file layout.

Every room is a box with walls, floor and ceiling, furniture-like boxes (cabinets, shelves, tables
with legs), cylinders (bins, stools, lamps), spheres and wall posters, each with its own solid
texture (checker, stripes, bricks, wood rings, dots, value noise, colour blocks) evaluated at the
3D hit point, so the appearance of a surface is the same from every view. A handheld-scan
trajectory (an arc around the room centre looking out at the walls, with smooth hand jitter) is
ray cast with open3d's ``RaycastingScene``.

``detail`` > 0 multiplies every albedo by a fine fractal grain (:func:`fine_detail`; the
``synthetic-train`` card), ``test_scenes`` = N makes the last N rooms test-only (rooms never seen
in training, a generalisation check).

Written per frame, as 7-Scenes does: ``frame-XXXXXX.color.png`` (640x480 RGB),
``frame-XXXXXX.depth.png`` (uint16 mm; Kinect-like axial noise, grazing-angle and edge dropout,
speckle and blob holes written as 65535, no return as 0), ``frame-XXXXXX.pose.txt``
(camera-to-world). Per scene ``TrainSplit.txt`` / ``TestSplit.txt`` (the last sequence is test).
No ``camera-intrinsics.txt`` is written: like the official release, the 7-Scenes default
(fx = fy = 585, cx = 320, cy = 240) applies. Everything is a pure function of the seed.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from functools import lru_cache
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ..files import atomic_write_bytes, atomic_write_json, atomic_write_text, format_matrix
from ..protocol_spec import CameraSpec, SyntheticSpec
from ..types import Intrinsics

TEXTURES = ("checker", "stripes", "bricks", "wood", "dots", "noise", "blocks")


@dataclass(frozen=True)
class SyntheticConfig:
    """What to render: a card's ``[synthetic]`` and camera, with command-line overrides
    (:meth:`from_protocol`). Defaults are the card spec's (:class:`~i2pbench.protocol_spec.SyntheticSpec`,
    :class:`~i2pbench.protocol_spec.CameraSpec`)."""

    scenes: int = SyntheticSpec.scenes
    sequences_per_scene: int = SyntheticSpec.sequences_per_scene
    frames_per_sequence: int = SyntheticSpec.frames_per_sequence
    seed: int = SyntheticSpec.seed
    misregistration: bool = SyntheticSpec.misregistration
    detail: float = SyntheticSpec.detail            # amplitude of the fine albedo detail (0 = none)
    test_scenes: int = SyntheticSpec.test_scenes    # the last N rooms are test only (never seen in training)
    width: int = CameraSpec.width
    height: int = CameraSpec.height
    fx: float = CameraSpec.fx
    fy: float = CameraSpec.fy
    cx: float = CameraSpec.cx
    cy: float = CameraSpec.cy

    @classmethod
    def from_protocol(cls, protocol, scenes=None, seed=None, frames=None, sequences=None, misregistration=None):
        # the card's [synthetic] (the spec's defaults when it has none) and camera, then the overrides
        values = asdict(protocol.synthetic or SyntheticSpec()) | asdict(protocol.dataset.intrinsics)
        overrides = {"scenes": scenes, "sequences_per_scene": sequences, "frames_per_sequence": frames,
                     "seed": seed, "misregistration": misregistration}
        return cls(**values | {k: v for k, v in overrides.items() if v is not None})

    def __post_init__(self):
        if not (0.0 <= self.detail <= 1.0):
            raise ValueError(f"synthetic detail must be in [0, 1], got {self.detail}")
        if not (0 <= self.test_scenes < self.scenes or self.test_scenes == 0):
            raise ValueError(f"synthetic test_scenes must be below scenes ({self.scenes}), got {self.test_scenes}")

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height)


# ----------------------------------------------------------------------------------------------
# scene description (pure numpy; open3d is only touched when building the ray-casting scene)


@dataclass
class Part:
    """One primitive: kind ``box`` (size = full extents), ``cylinder`` (radius, height) or ``sphere``."""

    kind: str
    size: tuple
    centre: tuple
    yaw: float
    material: dict


def _material(rng: np.random.Generator, kinds=TEXTURES) -> dict:
    base = rng.uniform(0.15, 0.9, 3)
    other = np.clip(base * rng.uniform(0.3, 0.8) + rng.uniform(-0.25, 0.25, 3), 0.03, 0.97)
    if rng.random() < 0.5:
        other = np.clip(1.0 - base * rng.uniform(0.5, 1.0), 0.03, 0.97)
    return {
        "texture": str(rng.choice(kinds)),
        "a": base.round(4).tolist(), "b": other.round(4).tolist(),
        "scale": float(rng.uniform(0.04, 0.35)),
        "direction": (rng.normal(size=3) / 1.7).round(4).tolist(),
        "offset": rng.uniform(0, 10, 3).round(4).tolist(),
        "seed": int(rng.integers(0, 2**31 - 1)),
    }


def room_parts(seed: int, scene: int) -> tuple[list[Part], dict]:
    """Deterministic room layout.

    Returns:
        parts: primitives in world coordinates (metres, z up, floor at z = 0).
        room: ``{"width", "depth", "height"}`` of the interior, centred on the origin in x/y.
    """
    rng = np.random.default_rng([seed, scene, 11])
    w, d, h = rng.uniform(5.0, 7.0), rng.uniform(4.5, 6.0), rng.uniform(2.5, 3.0)
    t = 0.1  # wall thickness
    parts = [
        Part("box", (w + 2 * t, d + 2 * t, t), (0, 0, -t / 2), 0, _material(rng, ("checker", "wood", "noise", "bricks"))),
        Part("box", (w + 2 * t, d + 2 * t, t), (0, 0, h + t / 2), 0, _material(rng, ("noise", "dots", "stripes"))),
    ]
    wall_kinds = ("bricks", "stripes", "noise", "noise", "wood")
    for sx in (-1, 1):
        parts.append(Part("box", (t, d, h), (sx * (w + t) / 2, 0, h / 2), 0, _material(rng, wall_kinds)))
    for sy in (-1, 1):
        parts.append(Part("box", (w, t, h), (0, sy * (d + t) / 2, h / 2), 0, _material(rng, wall_kinds)))

    def along_wall(depth_m: float) -> tuple[float, float, float]:
        """A point just inside a random wall and the yaw that faces the room."""
        side = int(rng.integers(4))
        if side < 2:
            x = (w / 2 - depth_m / 2 - 0.02) * (1 if side else -1)
            return x, float(rng.uniform(-d / 2 + 0.6, d / 2 - 0.6)), np.pi / 2
        y = (d / 2 - depth_m / 2 - 0.02) * (1 if side == 3 else -1)
        return float(rng.uniform(-w / 2 + 0.6, w / 2 - 0.6)), y, 0.0

    # cabinets and shelves against the walls (size x along the wall, y into the room)
    for _ in range(int(rng.integers(8, 12))):
        sx, sy, sz = rng.uniform(0.5, 1.6), rng.uniform(0.3, 0.6), rng.uniform(0.4, 2.1)
        x, y, yaw = along_wall(sy)
        parts.append(Part("box", (sx, sy, sz), (x, y, sz / 2), yaw, _material(rng)))
        if rng.random() < 0.5:  # something standing on it
            parts.append(Part("box", (sx * 0.4, sy * 0.6, rng.uniform(0.1, 0.4)),
                              (x, y, sz + 0.12), yaw + rng.uniform(-0.3, 0.3), _material(rng)))
    # crates and boxes on the floor, loosely along the walls
    for _ in range(int(rng.integers(3, 7))):
        sx, sy, sz = rng.uniform(0.25, 0.7), rng.uniform(0.25, 0.7), rng.uniform(0.2, 0.6)
        x, y, yaw = along_wall(sy + rng.uniform(0.2, 1.0))
        parts.append(Part("box", (sx, sy, sz), (x, y, sz / 2), yaw + rng.uniform(-0.6, 0.6), _material(rng)))
    # posters on the walls (thin, high-frequency textures)
    for _ in range(int(rng.integers(4, 8))):
        pw, ph = rng.uniform(0.4, 1.2), rng.uniform(0.4, 1.0)
        x, y, yaw = along_wall(0.02)
        parts.append(Part("box", (pw, 0.02, ph), (x, y, rng.uniform(0.9, 1.8)), yaw,
                          _material(rng, ("blocks", "dots", "checker", "stripes"))))
    # tables with legs, in the band between the camera path and the walls
    for _ in range(int(rng.integers(2, 4))):
        tw, td, th = rng.uniform(0.8, 1.4), rng.uniform(0.5, 0.8), rng.uniform(0.65, 0.8)
        x, y, yaw = along_wall(td + 0.5)
        mat = _material(rng, ("wood", "noise", "checker"))
        parts.append(Part("box", (tw, td, 0.04), (x, y, th), yaw, mat))
        c, s = np.cos(yaw), np.sin(yaw)
        for lx in (-1, 1):
            for ly in (-1, 1):
                ox, oy = lx * (tw / 2 - 0.05), ly * (td / 2 - 0.05)
                parts.append(Part("box", (0.05, 0.05, th), (x + c * ox - s * oy, y + s * ox + c * oy, th / 2), yaw, mat))
    # cylinders (bins, stools, lamps) and a few spheres near the walls
    for _ in range(int(rng.integers(4, 8))):
        r, hh = rng.uniform(0.1, 0.3), rng.uniform(0.3, 1.3)
        x, y, _ = along_wall(2 * r + 0.7)
        parts.append(Part("cylinder", (r, hh), (x, y, hh / 2), 0, _material(rng)))
    for _ in range(int(rng.integers(1, 3))):
        r = rng.uniform(0.12, 0.3)
        x, y, _ = along_wall(2 * r + 0.6)
        parts.append(Part("sphere", (r,), (x, y, r), 0, _material(rng)))
    lights = [(float(rng.uniform(-w / 4, w / 4)), float(rng.uniform(-d / 4, d / 4)), h - 0.2) for _ in range(2)]
    return parts, {"width": w, "depth": d, "height": h, "lights": lights}


def trajectory(seed: int, scene: int, sequence: int, frames: int, room: dict) -> np.ndarray:
    """Handheld-scan camera poses.

    An arc of 100-200 degrees around the room centre (radius 0.4-0.8 m, 1.2-1.7 m high) looking
    outwards at the walls, with smooth position and orientation jitter (sums of slow sines).

    Returns:
        (frames, 4, 4) float64 ``world_from_cam`` (camera x right, y down, z forward).
    """
    rng = np.random.default_rng([seed, scene, sequence, 23])
    s = np.linspace(0.0, 1.0, frames)
    start = rng.uniform(0, 2 * np.pi)
    arc = rng.uniform(np.radians(100), np.radians(200)) * rng.choice([-1, 1])
    radius = rng.uniform(0.4, min(0.8, room["width"] / 2 - 1.8, room["depth"] / 2 - 1.8))
    height = rng.uniform(1.2, 1.7)

    def wobble(amplitude, n=3):
        out = np.zeros_like(s)
        for _ in range(n):
            out += amplitude / n * np.sin(2 * np.pi * (rng.uniform(0.5, 3.0) * s + rng.uniform()))
        return out

    angle = start + arc * s
    centre = np.stack([radius * np.cos(angle) + wobble(0.08), radius * np.sin(angle) + wobble(0.08),
                       height + wobble(0.06)], axis=1)
    yaw = angle + rng.uniform(-0.5, 0.5) + wobble(0.25)
    pitch = np.radians(rng.uniform(-35, -15)) + wobble(0.12)
    roll = wobble(0.05)
    poses = np.zeros((frames, 4, 4))
    up = np.array([0.0, 0.0, 1.0])
    for i in range(frames):
        f = np.array([np.cos(yaw[i]) * np.cos(pitch[i]), np.sin(yaw[i]) * np.cos(pitch[i]), np.sin(pitch[i])])
        x = np.cross(f, up)
        x /= np.linalg.norm(x)
        y = np.cross(f, x)
        c, sn = np.cos(roll[i]), np.sin(roll[i])
        x, y = c * x + sn * y, -sn * x + c * y
        poses[i, :3, :3] = np.stack([x, y, f], axis=1)
        poses[i, :3, 3] = centre[i]
        poses[i, 3, 3] = 1.0
    return poses


# ----------------------------------------------------------------------------------------------
# rendering


class RoomRenderer:
    """Ray casts one room; build once per process and reuse for all its frames."""

    def __init__(self, seed: int, scene: int, intrinsics: Intrinsics, detail: float = 0.0):
        import open3d as o3d

        self.parts, self.room = room_parts(seed, scene)
        self.intrinsics = intrinsics
        self.detail = detail
        self.scene = o3d.t.geometry.RaycastingScene()
        self.materials: dict[int, dict] = {}
        for part in self.parts:
            if part.kind == "box":
                mesh = o3d.geometry.TriangleMesh.create_box(*part.size)
                mesh.translate(-np.asarray(part.size) / 2)
            elif part.kind == "cylinder":
                mesh = o3d.geometry.TriangleMesh.create_cylinder(part.size[0], part.size[1], resolution=32)
            else:
                mesh = o3d.geometry.TriangleMesh.create_sphere(part.size[0], resolution=24)
            rot = o3d.geometry.get_rotation_matrix_from_xyz((0, 0, part.yaw))
            mesh.rotate(rot, center=(0, 0, 0))
            mesh.translate(part.centre)
            gid = self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            self.materials[int(gid)] = part.material
        k = intrinsics
        rows, cols = np.meshgrid(np.arange(k.height), np.arange(k.width), indexing="ij")
        # unnormalised directions with z = 1 in the camera frame: t_hit is then the z-depth
        self.dirs_cam = np.stack([(cols - k.cx) / k.fx, (rows - k.cy) / k.fy, np.ones_like(rows, float)], -1)

    def cast(self, world_from_cam: np.ndarray) -> dict[str, np.ndarray]:
        import open3d as o3d

        d = self.dirs_cam.reshape(-1, 3) @ world_from_cam[:3, :3].T
        o = np.broadcast_to(world_from_cam[:3, 3], d.shape)
        rays = o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32))
        ans = self.scene.cast_rays(rays)
        h, w = self.intrinsics.height, self.intrinsics.width
        t = ans["t_hit"].numpy().reshape(h, w)
        gid = ans["geometry_ids"].numpy().reshape(h, w).astype(np.int64)
        normals = ans["primitive_normals"].numpy().reshape(h, w, 3)
        points = world_from_cam[:3, 3] + d.reshape(h, w, 3) * np.where(np.isfinite(t), t, 0)[..., None]
        return {"z": t, "gid": gid, "normals": normals, "points": points, "dirs": d.reshape(h, w, 3)}

    def shade(self, hit: dict, rng: np.random.Generator) -> np.ndarray:
        """(H, W, 3) uint8 RGB: textured albedo, ambient + two point lights, sensor noise."""
        h, w = hit["z"].shape
        albedo = np.full((h * w, 3), 0.05)
        gid = hit["gid"].reshape(-1)
        pts = hit["points"].reshape(-1, 3)
        # group pixels by primitive once (sorting) instead of one full-image mask per material
        order = np.argsort(gid, kind="stable")
        uniq, starts = np.unique(gid[order], return_index=True)
        ends = np.append(starts[1:], len(order))
        for g, a, b in zip(uniq, starts, ends):
            if int(g) in self.materials:
                idx = order[a:b]
                albedo[idx] = texture(pts[idx], self.materials[int(g)])
                if self.detail > 0:
                    albedo[idx] *= fine_detail(pts[idx], self.materials[int(g)]["seed"], self.detail)[:, None]
        albedo = albedo.reshape(h, w, 3)
        n = hit["normals"].astype(np.float32)
        dirs = hit["dirs"].astype(np.float32)
        n = np.where((np.einsum("hwc,hwc->hw", n, dirs) > 0)[..., None], -n, n)
        pts = hit["points"].astype(np.float32)
        light = np.full((h, w), 0.32, np.float32)
        for lp in self.room["lights"]:
            to_l = np.asarray(lp, np.float32) - pts
            dist = np.sqrt(np.einsum("hwc,hwc->hw", to_l, to_l)) + 1e-6
            light += 0.75 * np.clip(np.einsum("hwc,hwc->hw", n, to_l) / dist, 0, 1) / (1 + 0.08 * dist ** 2)
        img = albedo.astype(np.float32) * light[..., None]
        img[~np.isfinite(hit["z"])] = 0.0
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(0.012)
        # display gamma through a lookup table (a power over 1M floats costs more than the ray cast)
        lut = ((np.linspace(0, 1, 4096) ** (1 / 1.4)) * 255 + 0.5).astype(np.uint8)
        return lut[(np.clip(img, 0, 1) * 4095 + 0.5).astype(np.int32)]


_HASH_AXES = (73856093, 19349663, 83492791)   # per-axis multipliers of the lattice hash
_HASH_SEED = 2654435761


def _mix01(h):
    """The lattice hash's final mix of the combined int64 key ``h`` (an array it may overwrite) to
    [0, 1]: the one place of these constants, so ``_hash01`` and ``_value_noise`` cannot drift."""
    h ^= h >> 13
    h *= 1274126177
    h ^= h >> 16
    h &= 0xFFFFFF
    return h / float(0xFFFFFF)


def _hash01(ix, iy, iz, seed):
    h = (ix * _HASH_AXES[0]) ^ (iy * _HASH_AXES[1]) ^ (iz * _HASH_AXES[2]) ^ (seed * _HASH_SEED)
    return _mix01(h)


def _value_noise(p: np.ndarray, seed: int) -> np.ndarray:
    """Trilinear lattice noise in [0, 1] for (N, 3) points (lattice spacing 1).

    The value at each of a cell's 8 corners is ``_hash01`` of the corner; the per-axis products of
    the hash and the per-axis weights are formed once and combined per corner (XOR and the int64
    wrap-around are exact, the weight products keep their order), so the result is bit for bit the
    per-corner evaluation at about half the cost: this noise is most of a frame's render time."""
    f = np.floor(p)
    i = f.astype(np.int64)
    t = p - f
    t = t * t * (3 - 2 * t)
    hx, hy, hz = ((i[:, k] * m, (i[:, k] + 1) * m) for k, m in enumerate(_HASH_AXES))
    wx, wy, wz = ((1 - t[:, k], t[:, k]) for k in range(3))
    salt = seed * _HASH_SEED
    out = np.zeros(len(p))
    for dx in (0, 1):
        for dy in (0, 1):
            hxy = hx[dx] ^ hy[dy]
            wxy = wx[dx] * wy[dy]
            for dz in (0, 1):
                h = hxy ^ hz[dz]
                h ^= salt
                w = wxy * wz[dz]
                w *= _mix01(h)
                out += w
    return out


def texture(points: np.ndarray, mat: dict) -> np.ndarray:
    """Solid texture: (N, 3) world points -> (N, 3) albedo in [0, 1]."""
    a, b = np.asarray(mat["a"]), np.asarray(mat["b"])
    s = mat["scale"]
    p = (points + np.asarray(mat["offset"])) / s
    kind = mat["texture"]
    seed = mat["seed"] % 100000
    if kind == "checker":
        v = (np.floor(p).astype(np.int64).sum(1) % 2).astype(float)
    elif kind == "stripes":
        v = (np.sin(2 * np.pi * (p @ np.asarray(mat["direction"]))) > 0).astype(float)
    elif kind == "bricks":
        row = np.floor(p[:, 2] * 2.5)
        shift = (row % 2) * 0.5
        mortar = (np.abs(p[:, 2] * 2.5 - row - 0.5) > 0.42) | (
            np.abs(((p[:, 0] + p[:, 1]) + shift) % 1.0 - 0.5) > 0.46)
        v = np.where(mortar, 1.0, 0.25 * _value_noise(p * 4, seed))
    elif kind == "wood":
        r = np.linalg.norm(p[:, :2] - 5.0, axis=1) + 0.6 * _value_noise(p * 1.5, seed)
        v = 0.5 + 0.5 * np.sin(2 * np.pi * r * 2.0)
    elif kind == "dots":
        q = p * 2.0
        v = (np.linalg.norm(q - np.round(q), axis=1) < 0.3).astype(float)
    elif kind == "blocks":
        cells = np.floor(p * 1.5).astype(np.int64)
        rgb = np.stack([_hash01(cells[:, 0], cells[:, 1], cells[:, 2], seed + k) for k in range(3)], 1)
        return np.clip(0.15 + 0.8 * rgb, 0, 1)
    else:  # multi-octave value noise
        v = 0.55 * _value_noise(p, seed) + 0.3 * _value_noise(p * 2.7, seed + 1) + 0.15 * _value_noise(p * 7.3, seed + 2)
        v = np.clip((v - 0.2) / 0.6, 0, 1)
    return a * (1 - v[:, None]) + b * v[:, None]


def fine_detail(points: np.ndarray, seed: int, amplitude: float) -> np.ndarray:
    """Multiplicative albedo detail, (N, 3) world points -> (N,) factors around 1.

    Flat, evenly coloured surfaces give a matcher nothing to localise pixels with, which is why
    the card used for training (``synthetic-train``) turns this on: a per-material fractal of
    value noise at 6, 2.5 and 1 cm lattice spacing (1 cm is ~3 px at 2 m in a 640x480 frame, 1.5 px
    at the CPU preset's 240x320) plus 4 mm speckle, so every surface carries the grain of plaster,
    fabric or wood. Factors lie in [1 - amplitude, 1 + 0.5 amplitude]; a pure function of the 3D
    point, so the detail is the same from every view.
    """
    seed = int(seed) % 100000
    v = (0.45 * _value_noise(points / 0.06, seed + 11) + 0.35 * _value_noise(points / 0.025, seed + 12)
         + 0.2 * _value_noise(points / 0.01, seed + 13))
    cells = np.floor(points / 0.004).astype(np.int64)
    speck = _hash01(cells[:, 0], cells[:, 1], cells[:, 2], seed + 14)
    v = np.clip((v - 0.25) / 0.5, 0, 1) * 0.8 + 0.2 * speck
    return 1.0 - amplitude + 1.5 * amplitude * v


def kinect_depth(hit: dict, rng: np.random.Generator, max_depth_m: float = 6.0) -> np.ndarray:
    """(H, W) uint16 mm depth with Kinect-like noise and holes (65535 = hole, 0 = no return).

    Axial noise sigma(z) = 1.2 mm + 1.9 mm * (z - 0.4)^2 (Nguyen et al. 2012); pixels seen at
    grazing angles (|cos| < 0.12) and 70 % of a 5-pixel band around depth discontinuities drop
    out; 0.3 % speckle and one to four elliptical blobs of holes per frame (specular/absorbing
    spots). Invalid pixels make up a few percent of a frame, as in 7-Scenes.
    """
    z = hit["z"].astype(np.float64)
    h, w = z.shape
    finite = np.isfinite(z)
    zf = np.where(finite, z, 0.0)
    noisy = zf + rng.normal(0, 1, z.shape) * (0.0012 + 0.0019 * (zf - 0.4) ** 2)
    mm = np.round(noisy * 1000.0)
    view = hit["dirs"] / np.linalg.norm(hit["dirs"], axis=-1, keepdims=True)
    cos = np.abs(np.sum(hit["normals"] * view, -1))
    hole = finite & (cos < 0.12)
    dz = np.zeros_like(zf)
    dz[:, 1:] = np.maximum(dz[:, 1:], np.abs(np.diff(zf, axis=1)))
    dz[1:, :] = np.maximum(dz[1:, :], np.abs(np.diff(zf, axis=0)))
    # structured-light sensors lose a band of a few pixels around depth discontinuities
    import cv2

    edges = (dz > 0.04 * np.maximum(zf, 0.5)).astype(np.uint8)
    band = cv2.dilate(edges, np.ones((5, 5), np.uint8)).astype(bool)
    hole |= band & (rng.random(z.shape) < 0.7)
    hole |= rng.random(z.shape) < 0.003
    rows, cols = np.ogrid[0:h, 0:w]
    for _ in range(int(rng.integers(1, 5))):
        cy, cx, ry, rx = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(6, 30), rng.uniform(6, 30)
        hole |= ((rows - cy) / ry) ** 2 + ((cols - cx) / rx) ** 2 < 1
    out = np.clip(mm, 1, 65534).astype(np.uint16)
    out[hole] = 65535
    out[~finite | (zf < 0.4) | (zf > max_depth_m)] = 0
    return out


# misregistration: the colour camera sits 3 cm to the right of the depth camera and is rotated by
# ~1 degree, which shifts colour by 10-20 px against depth at 1-3 m, like 7-Scenes' unregistered pair
_DEPTH_FROM_COLOR = np.array([
    [0.99985, -0.0, 0.017452, 0.03],
    [0.0, 1.0, 0.0, 0.0],
    [-0.017452, 0.0, 0.99985, 0.0],
    [0.0, 0.0, 0.0, 1.0],
])


@lru_cache(maxsize=4)
def _renderer(seed: int, scene: int, intr: Intrinsics, detail: float = 0.0) -> RoomRenderer:
    return RoomRenderer(seed, scene, intr, detail)


def render_frame(cfg: SyntheticConfig, scene: int, sequence: int, index: int, world_from_cam: np.ndarray):
    """Colour (H, W, 3) uint8 RGB and depth (H, W) uint16 mm of one frame."""
    r = _renderer(cfg.seed, scene, cfg.intrinsics, cfg.detail)
    rng = np.random.default_rng([cfg.seed, scene, sequence, index, 5])
    hit = r.cast(world_from_cam)
    depth = kinect_depth(hit, rng)
    color_hit = r.cast(world_from_cam @ _DEPTH_FROM_COLOR) if cfg.misregistration else hit
    return r.shade(color_hit, rng), depth


def scene_name(scene: int) -> str:
    return f"room{scene:02d}"


def _render_task(args):
    import cv2

    cfg, scene, sequence, index, pose, folder = args
    color, depth = render_frame(cfg, scene, sequence, index, pose)
    stem = Path(folder) / f"frame-{index:06d}"
    ok, png = cv2.imencode(".png", cv2.cvtColor(color, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    atomic_write_bytes(f"{stem}.color.png", png.tobytes())
    ok, png = cv2.imencode(".png", depth, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    atomic_write_bytes(f"{stem}.depth.png", png.tobytes())
    # the pose goes last: a frame with a pose file is complete
    atomic_write_text(f"{stem}.pose.txt", format_matrix(pose))
    return index


class RenderedConfigMismatch(ValueError):
    """The output folder holds renders of another configuration (another card version or options)."""


def render_dataset(root: str | Path, cfg: SyntheticConfig, workers: int = 2) -> dict:
    """Render (or finish rendering) the synthetic dataset under ``root`` in the 7-Scenes layout.

    Frames already on disk (all three files present) are kept, so an interrupted render resumes;
    a folder rendered with a different configuration is refused (:class:`RenderedConfigMismatch`,
    naming the settings that differ).

    Returns:
        ``{"frames", "rendered", "seconds", "frames_per_s"}``.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    card = root / "synthetic.json"
    want = asdict(cfg)
    if card.is_file():
        # fields added later (detail, test_scenes) take their defaults for folders rendered before
        have = asdict(SyntheticConfig()) | json.loads(card.read_text())
        if have != want:
            diff = ", ".join(f"{k}: {have.get(k)!r} there, {want[k]!r} asked" for k in want if have.get(k) != want[k])
            raise RenderedConfigMismatch(f"{root} holds a synthetic dataset rendered with other settings "
                                         f"({diff}); use another --out or delete the folder")
    atomic_write_json(card, want)
    tasks = []
    for scene in range(cfg.scenes):
        _, room = room_parts(cfg.seed, scene)
        sdir = root / scene_name(scene)
        n_seq = cfg.sequences_per_scene
        test = [n_seq] if n_seq > 1 else []
        if scene >= cfg.scenes - cfg.test_scenes:  # an unseen room: every sequence is test
            test = list(range(1, n_seq + 1))
        train = [q for q in range(1, n_seq + 1) if q not in test]
        atomic_write_text(sdir / "TrainSplit.txt", "".join(f"sequence{q}\n" for q in train))
        atomic_write_text(sdir / "TestSplit.txt", "".join(f"sequence{q}\n" for q in test))
        for q in range(1, n_seq + 1):
            folder = sdir / f"seq-{q:02d}"
            folder.mkdir(parents=True, exist_ok=True)
            poses = trajectory(cfg.seed, scene, q, cfg.frames_per_sequence, room)
            for i, pose in enumerate(poses):
                if not (folder / f"frame-{i:06d}.pose.txt").is_file():
                    tasks.append((cfg, scene, q, i, pose, str(folder)))
    t0 = time.perf_counter()
    if workers > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            list(pool.map(_render_task, tasks, chunksize=8))
    else:
        for t in tasks:
            _render_task(t)
    secs = time.perf_counter() - t0
    total = cfg.scenes * cfg.sequences_per_scene * cfg.frames_per_sequence
    return {"frames": total, "rendered": len(tasks), "seconds": secs,
            "frames_per_s": len(tasks) / secs if secs > 0 and tasks else 0.0}
