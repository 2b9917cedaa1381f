"""Checkpoints: exact restore, corruption detection and fallback, retention."""

from __future__ import annotations

import hashlib
import os
import tracemalloc
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zstandard

from replay.checkpoint import (
    _HEADER,
    FORMAT_VERSION,
    MAGIC,
    CheckpointError,
    _encode,
    encode_checkpoint,
    decode_checkpoint,
    list_checkpoints,
    load_latest,
    read_tables,
    save_checkpoint,
    write_checkpoint,
)
from sag.sections.replay import ReplayConfig, TableConfig
from replay.table import Table


def _filled(name: str, seed: int, **kw) -> Table:
    cfg = TableConfig(name=name, max_items=50, samples_per_insert=4.0, error_buffer=400.0, min_size_to_sample=5, **kw)
    table = Table(cfg, rng=seed)
    rng = np.random.default_rng(seed + 100)
    for i in range(70):  # 20 evictions
        table.insert(
            rng.bytes(int(rng.integers(1, 64))),
            {"primitive": name, "reward": float(i % 3 == 0), "actor": f"a{i % 4}"},
            priority=float(rng.random()) if i % 2 else None,
        )
    for _ in range(5):
        batch = table.sample(8)
        table.update_priorities([s.key for s in batch] + [0], rng.random(9))
    return table


def _tables() -> dict[str, Table]:
    return {"push": _filled("push", 1), "grasp": _filled("grasp", 2, sampler="uniform")}


def _assert_same_state(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key])
            assert a[key].dtype == b[key].dtype
        else:
            assert a[key] == b[key], key


def test_restore_gives_exactly_the_same_tables(tmp_path: Path) -> None:
    tables = _tables()
    path = write_checkpoint(tmp_path, tables, keep=3)
    restored, used, skipped = load_latest(tmp_path)
    assert used == path and skipped == [] and restored.keys() == tables.keys()
    for name, table in tables.items():
        _assert_same_state(table.state(), restored[name].state())
        assert restored[name].info() == table.info()
        # the saved generator continues: the same samples come out of both
        a, b = table.sample(16), restored[name].sample(16)
        assert [(s.key, s.probability, s.weight, s.times_sampled, s.data, s.meta) for s in a] == [
            (s.key, s.probability, s.weight, s.times_sampled, s.data, s.meta) for s in b
        ]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_restored_tables_sample_alike_for_the_same_seed(tmp_path: Path) -> None:
    table = _tables()["push"]
    save_checkpoint(tmp_path / "replay-00000001.ckpt", {"push": table})
    state = table.state()
    one = Table.from_state(table.cfg, state, rng=7).sample(32)
    two = read_tables(tmp_path / "replay-00000001.ckpt")["push"]
    two = Table.from_state(table.cfg, two.state(), rng=7).sample(32)
    assert [s.key for s in one] == [s.key for s in two]
    assert [s.weight for s in one] == [s.weight for s in two]


def _corrupt(path: Path, how: str) -> None:
    blob = bytearray(path.read_bytes())
    if how == "truncate":
        path.write_bytes(bytes(blob[: len(blob) - 17]))
    elif how == "flip":
        blob[len(blob) // 2] ^= 0x10
        path.write_bytes(bytes(blob))
    elif how == "magic":
        path.write_bytes(b"NOTMAGIC" + bytes(blob[8:]))
    else:
        path.write_bytes(bytes(blob[:20]))


@pytest.mark.parametrize(
    "how,reason",
    [
        ("truncate", "truncated body"),
        ("flip", "sha256 mismatch"),
        ("magic", "bad magic"),
        ("header", "truncated header"),
    ],
)
def test_a_corrupt_newest_checkpoint_falls_back_to_the_previous(tmp_path: Path, how: str, reason: str) -> None:
    tables = _tables()
    older = write_checkpoint(tmp_path, tables, keep=3)
    expected = {name: t.state() for name, t in tables.items()}
    tables["push"].insert(b"newer", {"reward": 1.0})
    newest = write_checkpoint(tmp_path, tables, keep=3)
    _corrupt(newest, how)
    restored, used, skipped = load_latest(tmp_path)
    assert used == older
    assert len(skipped) == 1 and skipped[0][0] == newest and reason in skipped[0][1]
    for name, state in expected.items():
        _assert_same_state(state, restored[name].state())
    with pytest.raises(CheckpointError, match=reason):
        decode_checkpoint(newest.read_bytes())


def test_no_good_checkpoint_returns_nothing(tmp_path: Path) -> None:
    assert load_latest(tmp_path / "missing") == ({}, None, [])
    first = write_checkpoint(tmp_path, _tables())
    second = write_checkpoint(tmp_path, _tables())
    _corrupt(first, "flip")
    _corrupt(second, "truncate")
    tables, used, skipped = load_latest(tmp_path)
    assert tables == {} and used is None and [p for p, _ in skipped] == [second, first]


def test_only_the_newest_k_are_kept(tmp_path: Path) -> None:
    tables = {"push": _filled("push", 3)}
    paths = [write_checkpoint(tmp_path, tables, keep=2) for _ in range(5)]
    assert list_checkpoints(tmp_path) == [paths[4], paths[3]]
    assert paths[4].name == "replay-00000005.ckpt"


def test_the_running_config_wins_and_smaller_tables_drop_the_oldest(tmp_path: Path) -> None:
    table = _filled("push", 4)
    write_checkpoint(tmp_path, {"push": table})
    small = TableConfig(
        name="push", max_items=10, samples_per_insert=4.0, error_buffer=400.0, min_size_to_sample=5, alpha=0.0
    )
    restored, _, _ = load_latest(tmp_path, ReplayConfig(tables=(small,)))
    info, before = restored["push"].info(), table.info()
    assert restored["push"].cfg == small
    assert info["items"] == 10 and info["first_key"] == before["next_key"] - 10
    assert info["evictions"] == before["evictions"] + before["items"] - 10
    assert [s.probability for s in restored["push"].sample(4)] == [0.1] * 4  # alpha 0


def test_an_inconsistent_state_is_rejected(tmp_path: Path) -> None:
    table = _filled("push", 5)
    state = table.state()
    state["priorities"] = state["priorities"][:-1]
    with pytest.raises(ValueError, match="lengths"):
        Table.from_state(table.cfg, state)


def _big_table(n: int = 80, item: int = 100_000) -> Table:
    table = Table(TableConfig(name="push", max_items=2 * n), rng=0)
    for i in range(n):
        table.insert(os.urandom(item + i), {"reward": 0.0, "actor": "a0", "seq": i + 1})
    return table


def test_a_checkpoint_is_written_and_read_as_a_stream(tmp_path: Path) -> None:
    """Writing holds no copy of the tables (the old single buffer held three: packed,
    compressed, header + body); reading holds the tables and a bounded buffer, not the file
    and the whole uncompressed document beside them."""
    table = _big_table()
    size = table.info()["bytes"]
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        path = save_checkpoint(tmp_path / "replay-00000001.ckpt", {"push": table})
        written = tracemalloc.get_traced_memory()[1] - base
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        restored = read_tables(path)
        read = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert restored["push"].state()["data"] == table.state()["data"]
    assert written < 0.25 * size, (written, size)
    assert read < 1.75 * size, (read, size)  # the tables themselves, and 1 MiB buffers


def test_a_checkpoint_of_the_single_buffer_format_still_reads() -> None:
    """Files written before the stream (one zstd frame with its content size) restore alike."""
    table = _filled("push", 6)
    packed = msgpack.packb({"created_unix": 1.0, "tables": {"push": table.state()}}, default=_encode, use_bin_type=True)
    body = zstandard.ZstdCompressor(level=3).compress(packed)
    blob = _HEADER.pack(MAGIC, FORMAT_VERSION, len(body), hashlib.sha256(body).digest()) + body
    _assert_same_state(decode_checkpoint(blob)["tables"]["push"], table.state())
    assert encode_checkpoint({"push": table})[_HEADER.size :] != body  # the stream's frame differs
    extra = zstandard.ZstdCompressor(level=3).compress(packed + msgpack.packb(1))
    blob = _HEADER.pack(MAGIC, FORMAT_VERSION, len(extra), hashlib.sha256(extra).digest()) + extra
    with pytest.raises(CheckpointError, match="data after the document"):
        decode_checkpoint(blob)
