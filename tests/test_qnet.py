"""SagQNet: rotation geometry, batched orientations, ablations, trunks."""

from __future__ import annotations

import math

import pytest
import torch

from sag.qnet import NetConfig, SagQNet, rotate, rotation_matrices

torch.set_num_threads(1)
SIZE = 32


def _net(**kw: object) -> SagQNet:
    torch.manual_seed(0)
    cfg = dict(trunk="small", heightmap_size=SIZE)
    cfg.update(kw)
    return SagQNet(NetConfig(**cfg)).eval()


def _states(b: int, seed: int = 1) -> torch.Tensor:
    return torch.rand(b, 6, SIZE, SIZE, generator=torch.Generator().manual_seed(seed))


def test_rotate_quarter_turn_matches_rot90_and_inverts() -> None:
    x = torch.rand(2, 3, 10, 10, generator=torch.Generator().manual_seed(0))
    before, after = rotation_matrices(torch.tensor([math.pi / 2, math.pi / 2]))
    y = rotate(x, before)
    torch.testing.assert_close(y, torch.rot90(x, 1, (2, 3)), atol=1e-5, rtol=0)
    torch.testing.assert_close(rotate(y, after), x, atol=1e-5, rtol=0)


def test_batched_rotations_equal_one_by_one() -> None:
    net = _net()
    x = _states(2)
    with torch.no_grad():
        push, grasp = net(x)
        assert push.shape == grasp.shape == (2, 16, SIZE, SIZE)
        for r in range(16):
            p1, g1 = net(x, torch.full((2,), r, dtype=torch.long))
            assert p1.shape == (2, 1, SIZE, SIZE)
            torch.testing.assert_close(p1[:, 0], push[:, r], atol=1e-5, rtol=0)
            torch.testing.assert_close(g1[:, 0], grasp[:, r], atol=1e-5, rtol=0)
        mixed_p, _ = net(x, torch.tensor([3, 11]))
    torch.testing.assert_close(mixed_p[:, 0], push[[0, 1], [3, 11]], atol=1e-5, rtol=0)
    # different orientations really see differently rotated inputs
    assert (push[:, 0] - push[:, 3]).abs().max() > 1e-4


@pytest.mark.parametrize("kw", [{}, {"q_upsample": "centred", "push_lookahead": 6}], ids=["bilinear", "centred"])
def test_quarter_turn_equivariance(kw: dict) -> None:
    """Rotating the scene by 90 degrees maps orientation r to r + k/4, rotated likewise (also
    with the centred Q sampling and PushNet's lookahead, which live in the rotated frame)."""
    net = _net(num_rotations=4, **kw)
    x = _states(1)
    with torch.no_grad():
        push, grasp = net(x)
        push2, grasp2 = net(torch.rot90(x, -1, (2, 3)))
    for r in range(4):
        torch.testing.assert_close(push2[:, (r + 1) % 4], torch.rot90(push[:, r], -1, (1, 2)), atol=1e-5, rtol=0)
        torch.testing.assert_close(grasp2[:, (r + 1) % 4], torch.rot90(grasp[:, r], -1, (1, 2)), atol=1e-5, rtol=0)


@pytest.mark.parametrize(
    "use_h,use_m,channels", [(True, True, 6), (False, True, 5), (True, False, 5), (False, False, 4)]
)
def test_ablation_channels(use_h: bool, use_m: bool, channels: int) -> None:
    net = _net(use_mask_h=use_h, use_mask_m=use_m)
    first_convs = [blk.conv1.in_channels for blk in net.extractor.blocks]
    assert sum(first_convs) == channels
    x = _states(1)
    with torch.no_grad():
        base, _ = net(x, torch.tensor([2]))
        for ch, used in ((4, use_h), (5, use_m)):
            changed = x.clone()
            changed[:, ch] = 1.0 - changed[:, ch]
            out, _ = net(changed, torch.tensor([2]))
            assert ((out - base).abs().max() > 1e-6) == used, f"channel {ch} used={used}"


@pytest.mark.parametrize("trunk,layers", [("resnet18", 3), ("resnet18", 4), ("densenet121", 3)])
def test_real_trunks_shapes(trunk: str, layers: int) -> None:
    net = _net(trunk=trunk, resnet_layers=layers)
    with torch.no_grad():
        push, grasp = net(_states(2), torch.tensor([0, 7]))
    assert push.shape == grasp.shape == (2, 1, SIZE, SIZE)
    assert torch.isfinite(push).all() and torch.isfinite(grasp).all()


def test_head_parameters_are_disjoint_and_cover_the_net() -> None:
    net = _net()
    push = {id(p) for p in net.push_net_parameters()}
    grasp = {id(p) for p in net.grasp_net_parameters()}
    shared = {id(p) for p in net.shared_parameters()}
    assert not (push & grasp) and not (push & shared) and not (grasp & shared)
    assert push | grasp | shared == {id(p) for p in net.parameters()}


def test_trunk_weights_loaded_from_local_file(tmp_path) -> None:
    donor = _net()
    torch.manual_seed(123)
    with torch.no_grad():
        for p in donor.trunk.parameters():
            p.add_(torch.randn_like(p))
    path = tmp_path / "trunk.pt"
    torch.save(donor.trunk.state_dict(), path)
    net = _net(trunk_weights=str(path))
    for (k, a), b in zip(donor.trunk.state_dict().items(), net.trunk.state_dict().values()):
        assert torch.equal(a, b), k
    bad = tmp_path / "bad.pt"
    torch.save({"nothing.weight": torch.zeros(3)}, bad)
    with pytest.raises(ValueError, match="trunk_weights"):
        _net(trunk_weights=str(bad))


def test_config_validation_and_input_checks() -> None:
    with pytest.raises(ValueError, match="NetConfig.trunk"):
        NetConfig(trunk="vgg")
    with pytest.raises(ValueError, match="NetConfig.resnet_layers"):
        NetConfig(resnet_layers=2)
    net = _net()
    with pytest.raises(ValueError, match="expects"):
        net(torch.zeros(1, 5, SIZE, SIZE))
    with pytest.raises(ValueError, match="rotations"):
        net(_states(2), torch.tensor([1]))


def test_small_skip_runs_the_heads_at_stride_4_and_keeps_the_equivariance() -> None:
    net = _net(small_skip=True, num_rotations=4)
    assert net.trunk.stride == 4 and net.trunk.fuse is not None
    x = _states(1)
    with torch.no_grad():
        feats = net.trunk(net.extractor(torch.zeros(1, 6, 64, 64)))
        assert feats.shape[-2:] == (16, 16) and feats.shape[1] == net.trunk.out_channels
        push, grasp = net(x)
        push2, _ = net(torch.rot90(x, -1, (2, 3)))
    assert push.shape == grasp.shape == (1, 4, SIZE, SIZE)
    for r in range(4):
        torch.testing.assert_close(push2[:, (r + 1) % 4], torch.rot90(push[:, r], -1, (1, 2)), atol=1e-5, rtol=0)
    # the fused stride-4 features reach the Q-map: the fuse layer changes it
    with torch.no_grad():
        net.trunk.fuse[0].weight.mul_(2.0)
        assert (net(x)[0] - push).abs().max() > 1e-5
    with pytest.raises(ValueError, match="small_skip"):
        NetConfig(trunk="resnet18", small_skip=True)


def _field_centre(size: int, rotation: int, pixel: tuple[int, int], **kw: object) -> tuple[float, float]:
    """Where the push Q of ``pixel`` looks: the centroid of |dQ/dinput| of a net of positive
    constant convolutions (every field weighted evenly), relative to the pixel (rows, cols)."""
    cfg = NetConfig(
        trunk="small", heightmap_size=size, input_downsample=2, stem_width=2, small_width=4, head_width=8, **kw
    )
    net = SagQNet(cfg).eval()
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.Conv2d):
                m.weight.fill_(1.0 / m.weight[0].numel())
                if m.bias is not None:
                    m.bias.zero_()
    x = torch.ones(1, 6, size, size, requires_grad=True)
    push, _ = net(x, torch.tensor([rotation]))
    push[0, 0, pixel[0], pixel[1]].backward()
    g = x.grad[0].abs().sum(0)
    ys, xs = torch.meshgrid(torch.arange(size * 1.0), torch.arange(size * 1.0), indexing="ij")
    return float((g * ys).sum() / g.sum()) - pixel[0], float((g * xs).sum() / g.sum()) - pixel[1]


def test_centred_q_maps_read_the_field_on_the_pixel_and_lookahead_moves_it_along_the_push() -> None:
    size, pixel = 128, (64, 50)
    # the legacy upsample reads features centred (s - 1) / 2 map pixels up and left (stride 8
    # at input_downsample 2: 7 heightmap pixels)
    dy, dx = _field_centre(size, 0, (64, 64))
    assert abs(dy + 7) < 0.5 and abs(dx + 7) < 0.5
    dy, dx = _field_centre(size, 0, pixel, q_upsample="centred")
    assert abs(dy) < 0.5 and abs(dx) < 0.5
    # rotation 0 pushes along +col; rotation 4 of 16 (90 degrees) along +row
    dy, dx = _field_centre(size, 0, pixel, q_upsample="centred", push_lookahead=20)
    assert abs(dy) < 0.5 and abs(dx - 20) < 0.5
    dy, dx = _field_centre(size, 4, (50, 64), q_upsample="centred", push_lookahead=20)
    assert abs(dy - 20) < 0.5 and abs(dx) < 0.5
    with pytest.raises(ValueError, match="push_lookahead"):
        NetConfig(push_lookahead=10)
    with pytest.raises(ValueError, match="q_upsample"):
        NetConfig(q_upsample="nearest")
