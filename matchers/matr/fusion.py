"""Cross-modal fusion transformer of 2D3D-MATR: Fourier embeddings + [self, cross] x 3 post-LN blocks.

One layer per block is shared by both modalities; in cross blocks the image tokens attend to the
point tokens first, then the points attend to the already-updated image tokens.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def fourier_embedding(x: torch.Tensor, length: int = 10) -> torch.Tensor:
    """(..., D) -> (..., D + 2 * length * D): the raw input first, then for each frequency 2^k
    (k < length, no pi) sin of every coordinate followed by cos of every coordinate. This order was
    fixed against the reference fixture's block-0 tokens (exact)."""
    freqs = 2.0 ** torch.arange(length, dtype=x.dtype, device=x.device)
    ang = (x.unsqueeze(-1) * freqs).transpose(-1, -2)                # (..., L, D)
    emb = torch.cat([ang.sin(), ang.cos()], dim=-1).flatten(-2)     # (..., L * 2D)
    return torch.cat([x, emb], dim=-1)


class MultiHeadAttention(nn.Module):
    def __init__(self, d_model: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.q_token_layer = nn.Linear(d_model, d_model)
        self.k_token_layer = nn.Linear(d_model, d_model)
        self.v_token_layer = nn.Linear(d_model, d_model)

    def forward(self, q, k, v, k_masks=None):
        b, n, c = q.shape
        h = self.num_heads

        def split(t):
            return t.view(b, -1, h, c // h).transpose(1, 2)        # (B, h, N, c/h)

        qh, kh, vh = split(self.q_token_layer(q)), split(self.k_token_layer(k)), split(self.v_token_layer(v))
        scores = qh @ kh.transpose(-1, -2) / math.sqrt(c // h)
        if k_masks is not None:
            scores = scores.masked_fill(~k_masks[:, None, None, :], float("-inf"))
        out = F.softmax(scores, dim=-1) @ vh
        return out.transpose(1, 2).reshape(b, n, c)


class AttentionLayer(nn.Module):
    def __init__(self, d_model: int, num_heads: int):
        super().__init__()
        self.attention = MultiHeadAttention(d_model, num_heads)
        self.linear = nn.Linear(d_model, d_model)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, q, k, v, k_masks=None):
        return self.norm(q + self.linear(self.attention(q, k, v, k_masks)))


class FeedForward(nn.Module):
    def __init__(self, d_model: int, expansion: int = 2):
        super().__init__()
        self.expand = nn.Linear(d_model, d_model * expansion)
        self.squeeze = nn.Linear(d_model * expansion, d_model)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, x):
        return self.norm(x + self.squeeze(F.relu(self.expand(x))))


class TransformerLayer(nn.Module):
    def __init__(self, d_model: int, num_heads: int):
        super().__init__()
        self.attention = AttentionLayer(d_model, num_heads)
        self.output = FeedForward(d_model)

    def forward(self, q, k, v, k_masks=None):
        return self.output(self.attention(q, k, v, k_masks))


class CrossModalFusionModule(nn.Module):
    """Args: img_input_dim, pcd_input_dim (backbone widths), output_dim, hidden_dim, num_heads, blocks."""

    def __init__(self, img_input_dim: int, pcd_input_dim: int, output_dim: int, hidden_dim: int, num_heads: int,
                 blocks: tuple[str, ...] = ("self", "cross") * 3, embedding_dim: int = 10):
        super().__init__()
        self.embedding_dim = embedding_dim
        self.img_emb_proj = nn.Linear(embedding_dim * 4 + 2, hidden_dim)
        self.pcd_emb_proj = nn.Linear(embedding_dim * 6 + 3, hidden_dim)
        self.img_in_proj = nn.Linear(img_input_dim, hidden_dim)
        self.pcd_in_proj = nn.Linear(pcd_input_dim, hidden_dim)
        self.out_proj = nn.Linear(hidden_dim, output_dim)
        self.blocks = tuple(blocks)
        self.transformer = nn.ModuleList(TransformerLayer(hidden_dim, num_heads) for _ in self.blocks)

    def tokens(self, img_feats, img_pixels, pcd_feats, pcd_points):
        """Block-0 inputs: in_proj(features) + emb_proj(Fourier(coordinates)); points are mean-centred."""
        img = self.img_in_proj(img_feats) + self.img_emb_proj(fourier_embedding(img_pixels, self.embedding_dim))
        centred = pcd_points - pcd_points.mean(dim=1, keepdim=True)
        pcd = self.pcd_in_proj(pcd_feats) + self.pcd_emb_proj(fourier_embedding(centred, self.embedding_dim))
        return img, pcd

    def forward(self, img_feats, img_pixels, pcd_feats, pcd_points, img_masks=None, pcd_masks=None,
                return_blocks: bool = False):
        """img_feats (B, HW, Ci), img_pixels (B, HW, 2), pcd_feats (B, N, Cp), pcd_points (B, N, 3).

        Returns:
            (B, HW, Co) image and (B, N, Co) point features (and the per-block tokens if asked).
        """
        img, pcd = self.tokens(img_feats, img_pixels, pcd_feats, pcd_points)
        per_block = []
        for layer, kind in zip(self.transformer, self.blocks):
            if kind == "self":
                img = layer(img, img, img, img_masks)
                pcd = layer(pcd, pcd, pcd, pcd_masks)
            else:
                img = layer(img, pcd, pcd, pcd_masks)
                pcd = layer(pcd, img, img, img_masks)
            per_block.append((img, pcd))
        out = self.out_proj(img), self.out_proj(pcd)
        return (*out, per_block) if return_blocks else out
