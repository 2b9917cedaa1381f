"""Checkpoints (atomic, checksummed, weights_only) and the weight-broadcast arrays."""

from __future__ import annotations

import hashlib
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from learner import checkpoint
from sag.sections.learner import LearnerConfig
from learner.trainer import Trainer
from sag.qnet import NetConfig, SagQNet
from sag.weights import arrays_to_state_dict, chunk, join, pack_arrays, state_dict_to_arrays, unpack_arrays

torch.set_num_threads(1)
SIZE = 32
NET = NetConfig(trunk="small", heightmap_size=SIZE)


class NotATensor:
    """An arbitrary object: pickling it into a checkpoint must make the file unloadable."""

    def __init__(self) -> None:
        self.payload = "anything"


def _batch(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.rand(2, 6, SIZE, SIZE, generator=g),
        torch.tensor([[0, 4, 5, 1], [1, 9, 2, 6]]),
        torch.tensor([0.5, 1.5]),
        torch.rand(2, 6, SIZE, SIZE, generator=g),
        [0.0, 1.0],
    )


def _trained(steps: int) -> Trainer:
    trainer = Trainer(NET, LearnerConfig(stage=3, lr=1e-2, target_sync_steps=2))
    for _ in range(steps):
        trainer.train_step(*_batch())
    return trainer


def _params(trainer: Trainer) -> list[torch.Tensor]:
    return [t.clone() for t in trainer.net.state_dict().values()] + [
        t.clone() for t in trainer.target_net.state_dict().values()
    ]


def test_resume_continues_step_and_weights(tmp_path: Path) -> None:
    a = _trained(3)
    a.extra["replay_position"] = 1234
    path = checkpoint.save_step(tmp_path, a.state_dict())
    assert path.name == "ckpt-0000000003.pt"
    state, found = checkpoint.load_latest(tmp_path)
    assert found == path
    b = Trainer(NET, LearnerConfig(stage=1, lr=1e-2, target_sync_steps=2, seed=99))
    b.load_state_dict(state)
    assert b.step == 3 and b.stage == 3 and b.extra == {"replay_position": 1234}
    assert all(torch.equal(x, y) for x, y in zip(_params(a), _params(b)))
    sa, sb = a.train_step(*_batch(1)), b.train_step(*_batch(1))  # momentum restored too
    assert sa.step == sb.step == 4 and sa.loss == sb.loss
    assert all(torch.equal(x, y) for x, y in zip(_params(a), _params(b)))


def test_truncated_and_unsigned_checkpoints_are_skipped(tmp_path: Path) -> None:
    trainer = _trained(1)
    checkpoint.save_step(tmp_path, trainer.state_dict(), keep_last=5)
    trainer.train_step(*_batch())
    newest = checkpoint.save_step(tmp_path, trainer.state_dict(), keep_last=5)
    data = newest.read_bytes()
    newest.write_bytes(data[: len(data) // 2])
    state, path, skipped = checkpoint.find_latest(tmp_path)
    assert state["step"] == 1 and path.name == "ckpt-0000000001.pt"
    assert [s.path for s in skipped] == [newest] and "checksum" in skipped[0].reason
    Path(f"{path}.sha256").unlink()
    state, path, skipped = checkpoint.find_latest(tmp_path)
    assert state is None and path is None and "sidecar" in skipped[1].reason
    assert checkpoint.load_latest(tmp_path) == (None, None)


def test_a_sha256sum_sidecar_is_read(tmp_path: Path) -> None:
    """A checkpoint copied elsewhere and signed with ``sha256sum f > f.sha256`` loads."""
    path = checkpoint.save_step(tmp_path, _trained(1).state_dict())
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    Path(f"{path}.sha256").write_text(f"{digest}  {path.name}\n")
    assert checkpoint.load(path)["step"] == 1
    Path(f"{path}.sha256").write_text(f"{'0' * 64}  {path.name}\n")
    with pytest.raises(checkpoint.CheckpointError, match="checksum"):
        checkpoint.load(path)


def _write_signed(path: Path, obj: object) -> None:
    torch.save(obj, path)
    Path(f"{path}.sha256").write_text(hashlib.sha256(path.read_bytes()).hexdigest())


def test_pickled_object_and_non_dict_refused(tmp_path: Path) -> None:
    good = checkpoint.save_step(tmp_path, _trained(1).state_dict())
    evil = checkpoint.checkpoint_path(tmp_path, 7)
    _write_signed(evil, {"model": {}, "optimizer": {}, "stage": 1, "step": 7, "x": NotATensor()})
    plain = checkpoint.checkpoint_path(tmp_path, 5)
    _write_signed(plain, torch.zeros(3))
    state, path, skipped = checkpoint.find_latest(tmp_path)
    assert path == good and state["step"] == 1
    reasons = {s.path.name: s.reason for s in skipped}
    assert "weights_only" in reasons[evil.name] and "NotATensor" in reasons[evil.name]
    assert "not a state dict" in reasons[plain.name]


def test_keep_last_and_atomic_write(tmp_path: Path) -> None:
    trainer = _trained(0)
    for step in range(5):
        trainer.step = step
        checkpoint.save_step(tmp_path, trainer.state_dict(), keep_last=2)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == [
        "ckpt-0000000003.pt",
        "ckpt-0000000003.pt.sha256",
        "ckpt-0000000004.pt",
        "ckpt-0000000004.pt.sha256",
    ]


def test_arrays_round_trip_and_float16() -> None:
    torch.manual_seed(0)
    net = SagQNet(NET).eval()
    arrays = state_dict_to_arrays(net)
    assert set(arrays) == set(net.state_dict())
    assert arrays["push_head.body.0.weight"].dtype == np.float32
    assert arrays["push_head.body.1.num_batches_tracked"].dtype == np.int64
    blob = pack_arrays(arrays)
    torch.manual_seed(1)
    other = SagQNet(NET).eval()
    other.load_state_dict(arrays_to_state_dict(unpack_arrays(blob)))
    x = torch.rand(1, 6, SIZE, SIZE)
    with torch.no_grad():
        torch.testing.assert_close(other(x)[0], net(x)[0], atol=0, rtol=0)
        half = state_dict_to_arrays(net.state_dict(), np.float16)
        assert half["push_head.body.0.weight"].dtype == np.float16
        assert len(pack_arrays(half)) < 0.6 * len(blob)
        restored = arrays_to_state_dict(half)
        assert restored["push_head.body.0.weight"].dtype == torch.float32
        other.load_state_dict(restored)
        scale = net(x)[1].abs().max()
        assert (other(x)[1] - net(x)[1]).abs().max() < 0.05 * scale + 1e-3


@pytest.mark.parametrize("float_dtype", [np.float32, np.float16])
def test_encode_state_writes_the_bytes_of_encoding_the_arrays(float_dtype) -> None:
    """The learner's snapshot (sag.weights.encode_state) is byte for byte what encoding
    state_dict_to_arrays gives, for a network with int64 buffers and for odd shapes, and
    decodes to the same arrays."""
    from sag.weights import encode_state
    from sag.wire import decode_arrays, encode_arrays

    torch.manual_seed(0)
    net = SagQNet(NET).eval()
    want = encode_arrays(state_dict_to_arrays(net, float_dtype), level=0)
    got = encode_state(net, float_dtype)
    assert bytes(got) == bytes(want)
    odd = {
        "a": torch.arange(3, dtype=torch.float64),
        "n": torch.tensor(7),
        "e": torch.zeros(0, 2),
        "b": torch.tensor([True, False]),
        "h": torch.ones(5, 1, dtype=torch.float16),
        "s": torch.arange(10.0)[::2],
        "c": torch.arange(12.0).reshape(4, 3)[:, :1],  # strided views
        "t": torch.arange(12.0).reshape(3, 4).t(),
    }
    want_odd = encode_arrays(state_dict_to_arrays(odd, float_dtype), level=0)
    assert bytes(encode_state(odd, float_dtype)) == bytes(want_odd)
    back = decode_arrays(bytes(encode_state(odd, float_dtype)))
    assert back["n"].dtype == np.int64 and int(back["n"]) == 7 and back["e"].shape == (0, 2)
    assert back["a"].dtype == float_dtype and np.array_equal(back["a"], [0, 1, 2])
    bf = decode_arrays(bytes(encode_state({"bf": torch.full((3,), 1.5, dtype=torch.bfloat16)}, float_dtype)))
    assert bf["bf"].dtype == float_dtype and np.array_equal(bf["bf"], [1.5] * 3)  # NumPy has no bfloat16
    with pytest.raises(ValueError, match="float_dtype"):
        encode_state(net, np.float64)


def test_load_arrays_copies_a_version_into_a_network_in_place() -> None:
    """An actor's install (sag.weights.load_arrays): the received views go straight into the
    parameters and buffers, the same network as load_state_dict gives; float16 casts back;
    a missing, extra or misshapen array changes nothing and raises."""
    from sag.weights import encode_state, load_arrays
    from sag.wire import ArrayViews, check_arrays

    torch.manual_seed(0)
    src = SagQNet(NET).eval()
    torch.manual_seed(1)
    dst = SagQNet(NET).eval()
    ptr = dst.push_head.body[0].weight.data_ptr()
    views = check_arrays(bytes(encode_state(src)))
    assert isinstance(views, ArrayViews) and len(views) == len(src.state_dict())
    load_arrays(dst, views)
    assert dst.push_head.body[0].weight.data_ptr() == ptr  # in place: the tensors stay the network's
    x = torch.rand(1, 6, SIZE, SIZE)
    with torch.no_grad():
        torch.testing.assert_close(dst(x)[0], src(x)[0], atol=0, rtol=0)
        for name, t in dst.state_dict().items():
            assert torch.equal(t, src.state_dict()[name]), name
        load_arrays(dst, state_dict_to_arrays(src, np.float16))
        scale = src(x)[1].abs().max()
        assert (dst(x)[1] - src(x)[1]).abs().max() < 0.05 * scale + 1e-3
    good = state_dict_to_arrays(src)
    before = {k: v.clone() for k, v in dst.state_dict().items()}
    name = next(iter(good))
    for bad in (
        {k: v for k, v in good.items() if k != name},
        {**good, "extra": np.zeros(1, np.float32)},
        {**good, name: good[name].reshape(-1)[:-1]},
    ):
        with pytest.raises(ValueError, match="load_arrays"):
            load_arrays(dst, bad)
    assert all(torch.equal(before[k], v) for k, v in dst.state_dict().items())


def test_chunk_join() -> None:
    blob = bytes(random.Random(0).getrandbits(8) for _ in range(10_001))
    parts = chunk(blob, 1000)
    assert len(parts) == 11 and all(len(p.data) <= 1000 for p in parts)
    shuffled = parts[:]
    random.Random(1).shuffle(shuffled)
    assert join(shuffled) == blob
    with pytest.raises(ValueError, match="missing chunks"):
        join(parts[:-1])
    bad = parts[:]
    bad[3] = type(bad[3])(3, 11, bad[3].sha256, b"x" + bad[3].data[1:])
    with pytest.raises(ValueError, match="sha256 mismatch"):
        join(bad)
    assert join(chunk(b"", 10)) == b""


def test_init_from_starts_a_new_stage_but_a_restart_resumes_the_runs_own_checkpoint(tmp_path: Path, make_bus) -> None:
    """``learner.init_from`` (``--from``) seeds a run without checkpoints; once the run has
    its own, a restarted learner continues from those, not from ``init_from`` again."""
    from learner.main import Learner, LearnerMetrics
    from sag.config import load_config
    from sag.metrics import Metrics

    def only(primitive: int, seed: int):
        b = list(_batch(seed))
        b[1] = b[1].clone()
        b[1][:, 0] = primitive
        return b

    stage1 = Trainer(NET, LearnerConfig(stage=1, lr=1e-2))
    stage1.train_step(*only(0, 0))
    seed_path = checkpoint.save(tmp_path / "stage1.pt", stage1.state_dict())
    cfg = (
        load_config(environ={})
        .with_section("net", trunk="small", heightmap_size=SIZE)
        .with_section("learner", stage=2, init_from=str(seed_path), checkpoint_dir=str(tmp_path / "run"))
    )
    first = Learner(cfg, make_bus("learner", "a"), LearnerMetrics(Metrics("learner")))
    assert first.trainer.stage == 2 and first.trainer.step == 1
    for got, want in zip(first.trainer.net.state_dict().values(), stage1.net.state_dict().values()):
        assert torch.equal(got, want)
    first.trainer.train_step(*only(1, 1))
    first.save()
    again = Learner(cfg, make_bus("learner", "b"), LearnerMetrics(Metrics("learner")))
    assert again.trainer.stage == 2 and again.trainer.step == 2
