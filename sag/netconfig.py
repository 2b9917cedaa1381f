"""The Q-network's architecture settings, importable without torch (every role reads the
configuration; only the learner and the actors load the network itself: :mod:`sag.qnet`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from sag.sections import check_choices, choices

_PAD_MULTIPLE = 32

Trunk = Literal["densenet121", "resnet18", "small"]
TRUNKS = choices(Trunk)
QUpsample = Literal["bilinear", "centred"]


@dataclass(frozen=True)
class NetConfig:
    """Architecture of :class:`SagQNet`.

    Attributes:
        trunk: ``"densenet121"`` (the paper's), ``"resnet18"`` or ``"small"`` (a 4-layer
            conv, 0.25 M parameters, for tests and CPU smoke runs).
        num_rotations: k, the number of orientations (16: 22.5 degrees). In a loaded
            configuration it is ``env.num_rotations`` (the loader copies it; ``net`` may not set it).
        use_mask_h: feed h_t (the union of the hypotheses); False is "SaG no h_t".
        use_mask_m: feed m_t (the most-cluttered mask); False is "SaG no m_t".
        trunk_weights: path of a local ``state_dict`` file for the trunk (torchvision key
            names, e.g. a DenseNet-121 ``features.*`` dict); "" = random init.  Nothing is
            downloaded.  Tensors whose shape differs (the first conv, which here takes
            the extractor's channels, not RGB) are skipped.
        heightmap_size: H = W of the input heightmaps; inputs of another size are refused. In a
            loaded configuration it is ``env.heightmap_size`` (copied, like ``num_rotations``).
        resnet_layers: for ``resnet18``: 3 (up to layer3, 256 channels, stride 16) or 4
            (up to layer4, 512 channels, stride 32).
        stem_width: output channels of each input channel's share of the feature
            extractor: the RGB group's BasicBlock gives ``3 * stem_width`` channels, each
            single-channel group ``stem_width``.
        pad_for_rotation: pad to ``P >= H sqrt 2`` before rotating (VPG); False rotates
            the H x W map itself (about 2x cheaper, corners lost at oblique angles).
        input_downsample: the network reads the (padded) heightmaps average-pooled by this
            factor and its Q-maps are upsampled back to H x W (1 = full resolution, the
            paper's; 2 = 4 mm cells, 4x fewer operations, for CPU runs).
        small_width: channels of the ``small`` trunk's first layer (then 2x, 4x, 4x).
        head_width: channels of the first conv of PushNet and GraspNet (GTI: 128).
        small_skip: for ``small``: its stride-8 features upsampled and fused (1x1 conv) with its
            stride-4 ones, so the heads run at stride 4 (at ``input_downsample`` 2: 1.6 cm cells
            instead of 3.2 cm; about 1.8x the forward's operations).
        q_upsample: how the heads' stride-s maps become pixel Q-maps. ``"bilinear"`` (every
            committed checkpoint): ``interpolate(align_corners=False)``, which puts coarse cell j
            at pixel s j + (s - 1) / 2 while its receptive field is centred at s j, so each Q pixel
            reads features centred (s - 1) / 2 pixels behind and beside it (1.4 cm on each axis
            for the ``small`` trunk at ``input_downsample`` 2). ``"centred"``: each pixel reads the
            cell whose field is centred on it (bilinear between cells, ``grid_sample``).
        push_lookahead: with ``"centred"``, PushNet's Q at a push start reads the features
            centred this many heightmap pixels ahead along the push direction (the rotated
            frame's +x), so its field covers the stroke and where the pushed object stops instead
            of the free table behind the start (0: centred on the start; 25 = 5 cm at 2 mm, the
            middle of VPG's 10 cm stroke). GraspNet is never shifted.
    """

    trunk: Trunk = "densenet121"
    num_rotations: int = 16
    use_mask_h: bool = True
    use_mask_m: bool = True
    trunk_weights: str = ""
    heightmap_size: int = 224
    resnet_layers: int = 3
    stem_width: int = 4
    pad_for_rotation: bool = True
    input_downsample: int = 1
    small_width: int = 32
    head_width: int = 128
    small_skip: bool = False
    q_upsample: QUpsample = "bilinear"
    push_lookahead: int = 0

    def __post_init__(self) -> None:
        check_choices(self)
        if self.num_rotations < 1:
            raise ValueError(f"NetConfig.num_rotations must be >= 1, got {self.num_rotations}")
        if self.heightmap_size < 8:
            raise ValueError(f"NetConfig.heightmap_size must be >= 8, got {self.heightmap_size}")
        if self.resnet_layers not in (3, 4):
            raise ValueError(f"NetConfig.resnet_layers must be 3 or 4, got {self.resnet_layers}")
        if self.input_downsample not in (1, 2, 4):
            raise ValueError(f"NetConfig.input_downsample must be 1, 2 or 4, got {self.input_downsample}")
        if self.small_width < 1 or self.head_width < 1:
            raise ValueError("NetConfig.small_width and head_width must be >= 1")
        if self.small_skip and self.trunk != "small":
            raise ValueError(f"NetConfig.small_skip is for the small trunk, not {self.trunk!r}")
        if self.push_lookahead < 0:
            raise ValueError(f"NetConfig.push_lookahead must be >= 0, got {self.push_lookahead}")
        if self.push_lookahead and self.q_upsample != "centred":
            raise ValueError("NetConfig.push_lookahead needs q_upsample: centred")
        if self.stem_width < 1:
            raise ValueError(f"NetConfig.stem_width must be >= 1, got {self.stem_width}")

    @property
    def input_channels(self) -> tuple[int, ...]:
        """Indices of the State.as_network_input channels this network reads."""
        return (0, 1, 2, 3) + ((4,) if self.use_mask_h else ()) + ((5,) if self.use_mask_m else ())

    @property
    def padded_size(self) -> int:
        """P, the side of the square the trunk sees."""
        h = self.heightmap_size
        side = math.ceil(h * math.sqrt(2.0)) if self.pad_for_rotation else h
        return int(math.ceil(side / _PAD_MULTIPLE) * _PAD_MULTIPLE)
