"""KPConv-FPN point backbone of 2D3D-MATR in pure PyTorch (no compiled extension).

Pack mode, batch size 1: features are (N_i, C) per pyramid level; neighbour tables are (M, H)
int64 indices padded with the support count (see :mod:`.pyramid`). Outputs finest first:
[(N0, out), (N1, 2 d), (N2, 4 d), (N3, 16 d)] for ``init_dim`` d (decoders 24 d -> 8 d, 12 d -> 4 d,
6 d -> 2 d, then ``out_proj``).
"""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn as nn

from .layers import group_count

# 'k_015_center_3D' at unit radius (docs/protocol.md section 6): the centre plus 14 points
KERNEL_15 = [
    (0, 0, 0), (-0.498206, 0.418268, 0.117367), (-0.241236, -0.342140, -0.511548), (-0.282881, -0.586143, 0.115532),
    (0.290540, -0.100932, -0.585091), (0.428200, 0.399299, -0.306818), (-0.635865, -0.081964, -0.160904),
    (-0.431811, -0.147294, 0.478310), (-0.044666, 0.279732, 0.597233), (0.225524, -0.344625, 0.507947),
    (0.638892, -0.169149, -0.011901), (-0.225524, 0.344625, -0.507947), (0.490547, 0.268807, 0.352192),
    (0.252331, -0.597067, -0.129511), (0.034154, 0.658583, 0.045140),
]


def kernel_points(radius: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """(15, 3) kernel points: the fixed disposition, randomly rotated about z, jittered by N(0, 0.01^2)
    (at unit radius), scaled by ``radius``. Trained checkpoints store them; this only seeds new models."""
    k = torch.tensor(KERNEL_15, dtype=torch.float32)
    theta = float(torch.rand(1, generator=generator)) * 2 * math.pi
    c, s = math.cos(theta), math.sin(theta)
    rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    k = k @ rot.T + torch.randn(k.shape, generator=generator) * 0.01
    k[0] = 0.0  # the centre point stays fixed
    return k * radius


class GroupNormPackMode(nn.Module):
    """GroupNorm over all points of a (N, C) pack; state-dict key ``norm.*``."""

    def __init__(self, channels: int):
        super().__init__()
        self.norm = nn.GroupNorm(group_count(channels), channels)

    def forward(self, x):
        return self.norm(x.transpose(0, 1).unsqueeze(0)).squeeze(0).transpose(0, 1)


class UnaryBlock(nn.Module):
    """Linear + GroupNorm (+ LeakyReLU 0.2)."""

    def __init__(self, in_channels: int, out_channels: int, act: bool = True):
        super().__init__()
        self.mlp = nn.Linear(in_channels, out_channels)
        self.norm = GroupNormPackMode(out_channels)
        self.act = nn.LeakyReLU(0.2) if act else None

    def forward(self, x):
        x = self.norm(self.mlp(x))
        return self.act(x) if self.act is not None else x


class KPConv(nn.Module):
    """Rigid KPConv: linear influence max(0, 1 - |y - x_k| / sigma), output divided by the number of
    neighbours whose input feature row sums to > 0 (at least 1), as the reference."""

    INF = 1e6  # position of the padding support point

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, radius: float, sigma: float):
        super().__init__()
        if kernel_size != 15:
            raise ValueError("only the 15-point kernel disposition is implemented")
        self.sigma = sigma
        self.weights = nn.Parameter(torch.empty(kernel_size, in_channels, out_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels))
        nn.init.kaiming_uniform_(self.weights, a=math.sqrt(5))
        self.register_buffer("kernel_points", kernel_points(radius))

    def forward(self, q_points, s_points, s_feats, neighbor_indices):
        """q_points (M, 3), s_points (N, 3), s_feats (N, C_in), neighbor_indices (M, H) -> (M, C_out)."""
        m, h = neighbor_indices.shape
        pad_pts = torch.cat([s_points, torch.full_like(s_points[:1], self.INF)], 0)
        rel = gather_rows(pad_pts, neighbor_indices) - q_points.unsqueeze(1)        # (M, H, 3)
        # kernel point -> neighbour distances (M, K, H) in one fused pass, computed from the
        # coordinate differences (not as |a|^2 + |b|^2 - 2ab, whose cancellation would move
        # near-zero distances); geometry only, so no gradient flows here
        kp = self.kernel_points.expand(m, -1, -1)
        dist = torch.cdist(kp, rel, compute_mode="donot_use_mm_for_euclid_dist")
        influence = dist.div_(-self.sigma).add_(1.0).clamp_(min=0.0)  # 1 - d / sigma, >= 0  (M, K, H)
        pad_feats = torch.cat([s_feats, torch.zeros_like(s_feats[:1])], 0)
        nb_feats = gather_rows(pad_feats, neighbor_indices)                          # (M, H, C)
        k, c, d = self.weights.shape
        out = (influence @ nb_feats).reshape(m, k * c) @ self.weights.reshape(k * c, d)
        # neighbours whose feature row sums to > 0: decided on the support rows, then gathered
        alive = torch.cat([s_feats.sum(-1) > 0, torch.zeros(1, dtype=torch.bool, device=s_feats.device)])
        count = torch.clamp(alive[neighbor_indices].sum(-1), min=1)
        return out / count.unsqueeze(1) + self.bias


class KPConvBlock(nn.Module):
    def __init__(self, in_channels, out_channels, kernel_size, radius, sigma):
        super().__init__()
        self.conv = KPConv(in_channels, out_channels, kernel_size, radius, sigma)
        self.norm = GroupNormPackMode(out_channels)
        self.act = nn.LeakyReLU(0.2)

    def forward(self, q_points, s_points, s_feats, neighbor_indices):
        return self.act(self.norm(self.conv(q_points, s_points, s_feats, neighbor_indices)))


def gather_rows(table: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """``table[indices]`` for (N, C) table and (M, H) indices -> (M, H, C) through ``index_select``,
    whose backward is an ``index_add_`` (advanced indexing's backward, an accumulating
    ``index_put_``, is several times slower on CPU and dominated the KPConv training step)."""
    return table.index_select(0, indices.reshape(-1)).reshape(*indices.shape, table.shape[-1])


def local_maxpool(feats: torch.Tensor, neighbor_indices: torch.Tensor) -> torch.Tensor:
    """Max over each query's neighbours (padding reads a zero row). (N, C), (M, H) -> (M, C)."""
    pad = torch.cat([feats, torch.zeros_like(feats[:1])], 0)
    return gather_rows(pad, neighbor_indices).max(dim=1)[0]


class KPResidualBlock(nn.Module):
    """Bottleneck (C / 4) residual block; a strided block's shortcut is a local max-pool."""

    def __init__(self, in_channels, out_channels, kernel_size, radius, sigma, strided: bool = False):
        super().__init__()
        mid = out_channels // 4
        self.strided = strided
        self.unary1 = UnaryBlock(in_channels, mid)
        self.conv = KPConvBlock(mid, mid, kernel_size, radius, sigma)
        self.unary2 = UnaryBlock(mid, out_channels, act=False)
        self.unary_shortcut = UnaryBlock(in_channels, out_channels, act=False) if in_channels != out_channels else nn.Identity()
        self.act = nn.LeakyReLU(0.2)

    def forward(self, q_points, s_points, s_feats, neighbor_indices):
        residual = self.unary2(self.conv(q_points, s_points, self.unary1(s_feats), neighbor_indices))
        shortcut = local_maxpool(s_feats, neighbor_indices) if self.strided else s_feats
        return self.act(residual + self.unary_shortcut(shortcut))


def knn_interpolate(q_points, s_points, s_feats, neighbor_indices, eps: float = 1e-8):
    """Inverse-squared-distance interpolation over every non-padding neighbour column:
    w = 1 / (d^2 + eps), normalised by (sum w + eps). (M, 3), (N, 3), (N, C), (M, H) -> (M, C).

    The weighted sum is a sparse (M, N) x dense (N, C) product (CSR, H entries per row): it never
    materialises the (M, H, C) gathered features (1 GB for the paper preset's last decoder step),
    about 6x faster on CPU than gather + bmm, same values up to float summation order.
    """
    n = s_points.shape[0]
    m, h = neighbor_indices.shape
    valid = neighbor_indices < n
    idx = torch.where(valid, neighbor_indices, torch.zeros_like(neighbor_indices))
    sq = ((gather_rows(s_points, idx) - q_points.unsqueeze(1)) ** 2).sum(-1)         # (M, H)
    w = torch.where(valid, 1.0 / (sq + eps), torch.zeros_like(sq))
    w = w / (w.sum(-1, keepdim=True) + eps)
    crow = torch.arange(0, m * h + 1, h, device=idx.device)
    # the CSR product has no bfloat16 kernel: under autocast (training with --precision bf16) it
    # runs in float32 and the result keeps the features' dtype
    dtype = s_feats.dtype
    feats32 = s_feats.float()
    with warnings.catch_warnings(), torch.autocast(s_feats.device.type, enabled=False):
        warnings.simplefilter("ignore")  # "sparse CSR support is in beta"
        weights = torch.sparse_csr_tensor(crow, idx.reshape(-1), w.reshape(-1).float(), (m, n))
        return torch.sparse.mm(weights, feats32).to(dtype)


class PointBackbone(nn.Module):
    def __init__(self, input_dim: int, output_dim: int, init_dim: int, kernel_size: int, init_radius: float,
                 init_sigma: float):
        super().__init__()
        d, r, s = init_dim, init_radius, init_sigma
        self.encoder1_1 = KPConvBlock(input_dim, d, kernel_size, r, s)
        self.encoder1_2 = KPResidualBlock(d, 2 * d, kernel_size, r, s)
        self.encoder2_1 = KPResidualBlock(2 * d, 2 * d, kernel_size, r, s, strided=True)
        self.encoder2_2 = KPResidualBlock(2 * d, 4 * d, kernel_size, 2 * r, 2 * s)
        self.encoder2_3 = KPResidualBlock(4 * d, 4 * d, kernel_size, 2 * r, 2 * s)
        self.encoder3_1 = KPResidualBlock(4 * d, 4 * d, kernel_size, 2 * r, 2 * s, strided=True)
        self.encoder3_2 = KPResidualBlock(4 * d, 8 * d, kernel_size, 4 * r, 4 * s)
        self.encoder3_3 = KPResidualBlock(8 * d, 8 * d, kernel_size, 4 * r, 4 * s)
        self.encoder4_1 = KPResidualBlock(8 * d, 8 * d, kernel_size, 4 * r, 4 * s, strided=True)
        self.encoder4_2 = KPResidualBlock(8 * d, 16 * d, kernel_size, 8 * r, 8 * s)
        self.encoder4_3 = KPResidualBlock(16 * d, 16 * d, kernel_size, 8 * r, 8 * s)
        self.decoder3 = UnaryBlock(24 * d, 8 * d)
        self.decoder2 = UnaryBlock(12 * d, 4 * d)
        self.decoder1 = UnaryBlock(6 * d, 2 * d)
        self.out_proj = nn.Linear(2 * d, output_dim)

    def forward(self, feats, points, neighbors, subsampling, upsampling):
        """feats (N0, C_in); points / neighbors: 4 levels; subsampling / upsampling: 3 tables each.
        Returns the level-0 output (N0, output_dim) and the decoder / encoder maps of levels 1-3."""
        return self.decode(self.encode(feats, points, neighbors, subsampling), points, upsampling)

    def encode(self, feats, points, neighbors, subsampling) -> list:
        """The encoder's features of levels 0-3: (N0, 2d), (N1, 4d), (N2, 8d), (N3, 16d)."""
        p, nb, sub = points, neighbors, subsampling
        f1 = self.encoder1_2(p[0], p[0], self.encoder1_1(p[0], p[0], feats, nb[0]), nb[0])
        f2 = self.encoder2_1(p[1], p[0], f1, sub[0])
        f2 = self.encoder2_3(p[1], p[1], self.encoder2_2(p[1], p[1], f2, nb[1]), nb[1])
        f3 = self.encoder3_1(p[2], p[1], f2, sub[1])
        f3 = self.encoder3_3(p[2], p[2], self.encoder3_2(p[2], p[2], f3, nb[2]), nb[2])
        f4 = self.encoder4_1(p[3], p[2], f3, sub[2])
        f4 = self.encoder4_3(p[3], p[3], self.encoder4_2(p[3], p[3], f4, nb[3]), nb[3])
        return [f1, f2, f3, f4]

    def decode(self, enc: list, points, upsampling) -> list:
        """The decoder on :meth:`encode`'s features (the coarsest may be changed first)."""
        f1, f2, f3, f4 = enc
        p, up = points, upsampling
        l3 = self.decoder3(torch.cat([knn_interpolate(p[2], p[3], f4, up[2]), f3], 1))
        l2 = self.decoder2(torch.cat([knn_interpolate(p[1], p[2], l3, up[1]), f2], 1))
        l1 = self.decoder1(torch.cat([knn_interpolate(p[0], p[1], l2, up[0]), f1], 1))
        return [self.out_proj(l1), l2, l3, f4]
