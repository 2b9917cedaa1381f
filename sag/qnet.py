"""The SaG deep Q-network (paper section 4.1, Fig. 2): state -> PushNet / GraspNet Q-maps.

Pipeline for one forward pass (all orientations in one batch, no Python loop):

1. the 6-channel state (RGB [0, 1], height m, h_t, m_t) is reduced to the channels the
   config keeps (the ablations "SaG no h_t" / "SaG no m_t" drop those channels);
2. it is zero-padded to a square of side ``P >= H * sqrt(2)`` (a multiple of 32) so that
   no content is lost when rotating (VPG pads the same way);
3. it is rotated to every requested orientation with ONE ``affine_grid``/``grid_sample``;
4. a feature extractor (grasping-the-invisible style: each channel group, RGB / height /
   h_t / m_t, through its own residual BasicBlock, then concatenated), a trunk
   (DenseNet-121 features, ResNet-18 up to layer3 or layer4, or a small 4-layer conv)
   and the two heads (3x3 conv 128 -> BN/ReLU -> 1x1 conv 32 -> BN/ReLU -> 1x1 conv 1,
   as in grasping-the-invisible) give a coarse Q-map per orientation;
5. the maps are bilinearly upsampled to ``P x P``, rotated back and cropped to ``H x W``.

Rotation convention (shared with the actors): rotation index ``r`` is the angle
``theta = r * 2 pi / k`` counter-clockwise in the heightmap's (x = column, y = row) frame.
The state is rotated by ``-theta`` before the trunk, so a primitive whose direction is
``(cos theta, sin theta)`` in (x, y) points along +x (increasing column) in the rotated
frame; the push stroke and the grasp's closing axis are therefore defined along +x of
the rotated frame.  The affine matrices are VPG's.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models import densenet121, resnet18
from torchvision.models.resnet import BasicBlock

from sag.netconfig import TRUNKS, NetConfig  # noqa: F401  (re-exported: sag.qnet.NetConfig)


def rotation_matrices(angles: Tensor) -> tuple[Tensor, Tensor]:
    """Return the ``(N, 2, 3)`` affine matrices that rotate by ``-angle`` and back (VPG)."""
    c, s = torch.cos(angles), torch.sin(angles)
    z = torch.zeros_like(c)
    before = torch.stack([torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1)], 1)
    after = torch.stack([torch.stack([c, s, z], -1), torch.stack([-s, c, z], -1)], 1)
    return before, after


def rotate(x: Tensor, theta: Tensor) -> Tensor:
    """Resample ``x`` (N, C, H, W) with the affine matrices ``theta`` (N, 2, 3)."""
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def _conv_bn_relu(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class FeatureExtractor(nn.Module):
    """Each channel group (RGB, height, h_t, m_t) through its own residual BasicBlock."""

    def __init__(self, groups: list[int], width: int) -> None:
        super().__init__()
        self.groups = list(groups)
        blocks = []
        for cin in self.groups:
            cout = cin * width
            proj = nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout))
            blocks.append(BasicBlock(cin, cout, downsample=proj))
        self.blocks = nn.ModuleList(blocks)
        self.out_channels = sum(self.groups) * width

    def forward(self, x: Tensor) -> Tensor:
        parts = torch.split(x, self.groups, dim=1)
        return torch.cat([blk(p) for blk, p in zip(self.blocks, parts)], dim=1)


class DenseNetTrunk(nn.Module):
    """DenseNet-121 ``features`` (stride 32, 1024 channels) with a new first conv."""

    def __init__(self, cin: int) -> None:
        super().__init__()
        self.features = densenet121(weights=None).features
        self.features.conv0 = nn.Conv2d(cin, 64, 7, 2, 3, bias=False)
        nn.init.kaiming_normal_(self.features.conv0.weight)
        self.out_channels, self.stride = 1024, 32

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.features(x))


class ResNetTrunk(nn.Module):
    """ResNet-18 up to layer3 (stride 16) or layer4 (stride 32), torchvision key names."""

    def __init__(self, cin: int, layers: int) -> None:
        super().__init__()
        net = resnet18(weights=None)
        self.conv1 = nn.Conv2d(cin, 64, 7, 2, 3, bias=False)
        nn.init.kaiming_normal_(self.conv1.weight, mode="fan_out", nonlinearity="relu")
        self.bn1, self.relu, self.maxpool = net.bn1, net.relu, net.maxpool
        self.layer1, self.layer2, self.layer3 = net.layer1, net.layer2, net.layer3
        self.layer4 = net.layer4 if layers == 4 else None
        self.out_channels, self.stride = (512, 32) if layers == 4 else (256, 16)

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer3(self.layer2(self.layer1(x)))
        return self.layer4(x) if self.layer4 is not None else x


class SmallTrunk(nn.Module):
    """Four 3x3 conv/BN/ReLU layers (w, 2w, 4w, 4w channels; w = 32 by default), stride 8.

    ``skip``: the stride-8 output is upsampled to the stride-4 features of the second layer and
    fused with them (concatenation, 1x1 conv/BN/ReLU to 4w): stride 4, the same channels."""

    def __init__(self, cin: int, w: int = 32, skip: bool = False) -> None:
        super().__init__()
        self.body = nn.Sequential(
            _conv_bn_relu(cin, w, 2),
            _conv_bn_relu(w, 2 * w, 2),
            _conv_bn_relu(2 * w, 4 * w, 2),
            _conv_bn_relu(4 * w, 4 * w, 1),
        )
        self.fuse = (
            nn.Sequential(nn.Conv2d(6 * w, 4 * w, 1, bias=False), nn.BatchNorm2d(4 * w), nn.ReLU(inplace=True))
            if skip
            else None
        )
        self.out_channels, self.stride = 4 * w, 4 if skip else 8

    def forward(self, x: Tensor) -> Tensor:
        if self.fuse is None:
            return self.body(x)
        s4 = self.body[1](self.body[0](x))
        s8 = self.body[3](self.body[2](s4))
        up = F.interpolate(s8, size=s4.shape[-2:], mode="bilinear", align_corners=False)
        return self.fuse(torch.cat([up, s4], dim=1))


def build_trunk(cfg: NetConfig, cin: int) -> nn.Module:
    """The trunk named by ``cfg.trunk``, with ``trunk_weights`` loaded when given."""
    if cfg.trunk == "densenet121":
        trunk: nn.Module = DenseNetTrunk(cin)
    elif cfg.trunk == "resnet18":
        trunk = ResNetTrunk(cin, cfg.resnet_layers)
    else:
        trunk = SmallTrunk(cin, cfg.small_width, cfg.small_skip)
    if cfg.trunk_weights:
        load_trunk_weights(trunk, cfg.trunk_weights)
    return trunk


def load_trunk_weights(trunk: nn.Module, path: str) -> list[str]:
    """Copy the matching tensors of a local state_dict into ``trunk``; return the skipped keys."""
    loaded = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(loaded, dict):
        raise ValueError(f"NetConfig.trunk_weights {path!r} is not a state_dict")
    own = trunk.state_dict()
    take = {k: v for k, v in loaded.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    if not take:
        raise ValueError(
            f"NetConfig.trunk_weights {path!r} has no tensor matching the "
            f"{type(trunk).__name__} (wrong file or key names)"
        )
    trunk.load_state_dict(take, strict=False)
    return sorted(set(own) - set(take))


class QHead(nn.Module):
    """3x3 conv -> BN/ReLU -> 1x1 conv -> BN/ReLU -> 1x1 conv to one channel (GTI)."""

    def __init__(self, cin: int, width: int = 128) -> None:
        super().__init__()
        w2 = max(1, width // 4)
        self.body = nn.Sequential(
            nn.Conv2d(cin, width, 3, 1, 1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, w2, 1, bias=False),
            nn.BatchNorm2d(w2),
            nn.ReLU(inplace=True),
            nn.Conv2d(w2, 1, 1),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.body(x)


def _sample_centred(coarse: Tensor, size: tuple[int, int] | torch.Size, ahead: float) -> Tensor:
    """Pixel maps of ``size`` from stride-s cells whose receptive fields are centred at s j.

    Pixel (y, x) reads the cells at (y / s, (x + ahead) / s), bilinear between cells and the edge
    cell beyond them (``net.q_upsample: centred``; ``ahead`` in the map's pixels along +x)."""
    n, _, hc, wc = coarse.shape
    h, w = int(size[0]), int(size[1])
    sy, sx = h / hc, w / wc
    ys = torch.arange(h, device=coarse.device, dtype=coarse.dtype) / sy
    xs = (torch.arange(w, device=coarse.device, dtype=coarse.dtype) + ahead) / sx
    # grid_sample, align_corners=True: -1 and +1 are the centres of the first and last cells
    gy = ys * (2.0 / max(hc - 1, 1)) - 1.0
    gx = xs * (2.0 / max(wc - 1, 1)) - 1.0
    grid = torch.stack(torch.broadcast_tensors(gx[None, :], gy[:, None]), dim=-1)
    grid = grid.unsqueeze(0).expand(n, h, w, 2)
    return F.grid_sample(coarse, grid, mode="bilinear", padding_mode="border", align_corners=True)


class SagQNet(nn.Module):
    """Q-maps for pushing and grasping at every pixel and orientation.

    The feature extractor and trunk are shared by the two heads (grasping-the-invisible);
    ``push_net_parameters()`` / ``grasp_net_parameters()`` are the heads (PushNet phi_p,
    GraspNet phi_g) and ``shared_parameters()`` the extractor and trunk.
    """

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        groups = [3, 1] + [1] * (len(cfg.input_channels) - 4)
        self.register_buffer("channels", torch.tensor(cfg.input_channels), persistent=False)
        self.extractor = FeatureExtractor(groups, cfg.stem_width)
        self.trunk = build_trunk(cfg, self.extractor.out_channels)
        self.push_head = QHead(self.trunk.out_channels, cfg.head_width)
        self.grasp_head = QHead(self.trunk.out_channels, cfg.head_width)

    def push_net_parameters(self) -> list[nn.Parameter]:
        """PushNet phi_p's own parameters."""
        return list(self.push_head.parameters())

    def grasp_net_parameters(self) -> list[nn.Parameter]:
        """GraspNet phi_g's own parameters."""
        return list(self.grasp_head.parameters())

    def shared_parameters(self) -> list[nn.Parameter]:
        """The feature extractor's and trunk's parameters (used by both heads)."""
        return list(self.extractor.parameters()) + list(self.trunk.parameters())

    def forward(self, x: Tensor, rotations: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Return ``(push_q, grasp_q)``.

        Args:
            x: ``(B, 6, H, W)`` float states (State.as_network_input).
            rotations: None for all k orientations -> maps ``(B, k, H, W)``; or a
                LongTensor ``(B,)`` of one orientation per sample -> ``(B, 1, H, W)``.
        """
        b, c, h, w = x.shape
        size = self.cfg.heightmap_size
        if c != 6 or h != size or w != size:
            raise ValueError(f"SagQNet expects (B, 6, {size}, {size}) states, got {tuple(x.shape)}")
        k = self.cfg.num_rotations
        if rotations is None:
            rot = torch.arange(k, device=x.device).repeat(b)
            src = torch.arange(b, device=x.device).repeat_interleave(k)
        else:
            if rotations.shape != (b,):
                raise ValueError(f"rotations must have shape ({b},), got {tuple(rotations.shape)}")
            rot, src = rotations.to(x.device).long() % k, torch.arange(b, device=x.device)
        push, grasp = self._q_maps(x.index_select(1, self.channels), src, rot)
        m = k if rotations is None else 1
        return push.view(b, m, h, w), grasp.view(b, m, h, w)

    def _q_maps(self, x: Tensor, src: Tensor, rot: Tensor) -> tuple[Tensor, Tensor]:
        """Q-maps ``(N, H, W)`` for state ``src[n]`` at orientation ``rot[n]``."""
        h, side = x.shape[-1], self.cfg.padded_size
        lo = (side - h) // 2
        padded = F.pad(x, (lo, side - h - lo, lo, side - h - lo))
        ds = self.cfg.input_downsample
        if ds > 1:
            padded = F.avg_pool2d(padded, ds)
        angles = rot.to(x.dtype) * (2.0 * math.pi / self.cfg.num_rotations)
        before, after = rotation_matrices(angles)
        rotated = rotate(padded.index_select(0, src), before)
        feats = self.trunk(self.extractor(rotated))
        coarse = torch.cat([self.push_head(feats), self.grasp_head(feats)], dim=1)
        if self.cfg.q_upsample == "centred":
            ahead = self.cfg.push_lookahead / ds
            fine = torch.cat(
                [
                    _sample_centred(coarse[:, :1], rotated.shape[-2:], ahead),
                    _sample_centred(coarse[:, 1:], rotated.shape[-2:], 0.0),
                ],
                dim=1,
            )
        else:
            fine = F.interpolate(coarse, size=rotated.shape[-2:], mode="bilinear", align_corners=False)
        back = rotate(fine, after)
        if ds > 1:
            back = F.interpolate(back, size=(side, side), mode="bilinear", align_corners=False)
        back = back[:, :, lo : lo + h, lo : lo + h]
        return back[:, 0], back[:, 1]
