"""Image backbone (ResNet-style encoder + FPN decoder) and the image patch pyramid of 2D3D-MATR.

Shapes for a (B, 1, H, W) gray image with ``base`` channels (paper preset base = 128):
encoder 1/2 (base), 1/2 (base), 1/4 (2 base), 1/8 (4 base); outputs finest first:
[(B, out, H, W), (B, base, H/2, W/2), (B, 2 base, H/4, W/4), (B, 4 base, H/8, W/8)].
"""

from __future__ import annotations

import torch.nn as nn
import torch.nn.functional as F

from .layers import ConvBlock


class BasicBlock(nn.Module):
    """Two 3x3 conv blocks with a residual; a strided block's shortcut is a 3x3 conv + GroupNorm."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        self.conv1 = ConvBlock(in_channels, out_channels, 3, padding=1, stride=stride, dilation=dilation)
        self.conv2 = ConvBlock(out_channels, out_channels, 3, padding=1, dilation=dilation, act=False)
        self.identity = (nn.Identity() if stride == 1 else
                         ConvBlock(in_channels, out_channels, 3, padding=1, stride=stride, dilation=dilation, act=False))
        self.act = nn.LeakyReLU(0.2)

    def forward(self, x):
        return self.act(self.identity(x) + self.conv2(self.conv1(x)))


def _plain(cin: int, cout: int, k: int, padding: int = 0) -> ConvBlock:
    return ConvBlock(cin, cout, k, padding=padding, norm=False, act=False)


class ImageBackbone(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, base_channels: int, dilation: int = 1):
        super().__init__()
        b = base_channels
        self.encoder1 = ConvBlock(in_channels, b, 7, padding=3, stride=2)
        self.encoder2 = nn.Sequential(BasicBlock(b, b, 1, dilation), BasicBlock(b, b, 1, dilation))
        self.encoder3 = nn.Sequential(BasicBlock(b, 2 * b, 2, dilation), BasicBlock(2 * b, 2 * b, 1, dilation))
        self.encoder4 = nn.Sequential(BasicBlock(2 * b, 4 * b, 2, dilation), BasicBlock(4 * b, 4 * b, 1, dilation))
        self.decoder4_1 = _plain(4 * b, 4 * b, 1)
        self.decoder3_1 = _plain(2 * b, 4 * b, 1)
        self.decoder3_2 = nn.Sequential(ConvBlock(4 * b, 4 * b, 3, padding=1), _plain(4 * b, 2 * b, 3, 1))
        self.decoder2_1 = _plain(b, 2 * b, 1)
        self.decoder2_2 = nn.Sequential(ConvBlock(2 * b, 2 * b, 3, padding=1), _plain(2 * b, b, 3, 1))
        self.decoder1_1 = _plain(b, b, 1)
        self.decoder1_2 = nn.Sequential(ConvBlock(b, b, 3, padding=1), _plain(b, b, 3, 1))
        self.out_proj = _plain(b, out_channels, 1)

    def forward(self, x, fine_stride: int = 1):
        """x: (B, 1, H, W) mean-subtracted gray image. Returns the four maps, finest first.

        ``fine_stride`` 2 computes the fine map only at even rows and columns, (B, out, H/2, W/2):
        the last 3x3 conv runs with stride 2 (the same values as the full map at those pixels).
        Inference needs nothing else (patches sample every second pixel), so it skips 3/4 of the
        two costliest layers; training keeps the full map for the fine loss.
        """
        return self.decode(self.encode(x), x.shape[2:], fine_stride)

    def encode(self, x) -> list:
        """The encoder's four maps (B, b, H/2, W/2), (B, b, H/2, W/2), (B, 2b, H/4, W/4), (B, 4b, H/8, W/8)."""
        s1 = self.encoder1(x)
        s2 = self.encoder2(s1)
        s3 = self.encoder3(s2)
        return [s1, s2, s3, self.encoder4(s3)]

    def decode(self, enc: list, image_hw, fine_stride: int = 1) -> list:
        """The FPN decoder on :meth:`encode`'s maps (a plug-in may change the coarsest one, e.g.
        with attention, before decoding); returns what :meth:`forward` returns."""
        s1, s2, s3, s4 = enc
        lat4 = self.decoder4_1(s4)
        up = F.interpolate(lat4, size=s3.shape[2:], mode="bilinear", align_corners=True)
        lat3 = self.decoder3_2(self.decoder3_1(s3) + up)
        up = F.interpolate(lat3, size=s2.shape[2:], mode="bilinear", align_corners=True)
        lat2 = self.decoder2_2(self.decoder2_1(s2) + up)
        lat1 = self.decoder1_1(s1) + lat2
        fine = self.decoder1_2[0](F.interpolate(lat1, size=tuple(image_hw), mode="bilinear", align_corners=True))
        if fine_stride == 1:
            fine = self.decoder1_2[1](fine)
        else:
            conv = self.decoder1_2[1].conv
            fine = F.conv2d(fine, conv.weight, conv.bias, stride=fine_stride, padding=conv.padding)
        return [self.out_proj(fine), lat2, lat3, lat4]


class FeaturePyramid(nn.Module):
    """The image patch pyramid: level 1 = conv1x1 of the tokens, levels 2 and 3 = strided BasicBlocks then conv1x1."""

    def __init__(self, d_model: int):
        super().__init__()
        self.latent_1 = nn.Conv2d(d_model, d_model, kernel_size=1)
        self.latent_2 = nn.Conv2d(d_model, d_model, kernel_size=1)
        self.latent_3 = nn.Conv2d(d_model, d_model, kernel_size=1)
        self.downsample1 = BasicBlock(d_model, d_model, stride=2)
        self.downsample2 = BasicBlock(d_model, d_model, stride=2)

    def forward(self, feats):
        s2 = self.downsample1(feats)
        s3 = self.downsample2(s2)
        return self.latent_1(feats), self.latent_2(s2), self.latent_3(s3)
