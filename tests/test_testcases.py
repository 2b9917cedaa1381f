"""Test-case files: format, determinism, the committed sets."""

import numpy as np
import pytest

from sag.sections.env import EnvConfig
from actors.sim.env import SagEnv
from actors.sim.objects import NOVEL_POOL_IDS, NOVEL_SPLITS, NOVEL_TEST_IDS, NOVEL_TRAIN_IDS
from actors.sim.testcases import DEFAULT_SETS, NOVEL_SPLIT_OF, TESTCASE_DIR, TestCase, load_testcases, save_testcases
from lab.testcases import generate
from sag.types import Stage


def positions(case: TestCase) -> np.ndarray:
    return np.array([o.position + o.orientation for o in case.objects])


def test_same_seed_same_scene():
    a, b = generate("packed", 6, seed=7), generate("packed", 6, seed=7)
    np.testing.assert_allclose(positions(a), positions(b), atol=1e-6)
    assert [o.kind for o in a.objects] == [o.kind for o in b.objects]
    c = generate("packed", 6, seed=8)
    assert not np.allclose(positions(a)[:, :2], positions(c)[:, :2], atol=1e-3)


def test_round_trip(tmp_path):
    case = generate("pile", 5, seed=1, object_set="novel")
    case.save(tmp_path / "one.jsonl")
    back = TestCase.load(tmp_path / "one.jsonl")
    assert back.name == case.name and [o.kind for o in back.objects] == [o.kind for o in case.objects]
    np.testing.assert_allclose(positions(back), positions(case), atol=1e-7)
    save_testcases(tmp_path / "two.jsonl", [case, back])
    assert len(load_testcases(tmp_path / "two.jsonl")) == 2
    assert "pickle" not in (tmp_path / "one.jsonl").read_text()


def test_committed_sets():
    for name, (layout, n, object_set, count, seed0) in DEFAULT_SETS.items():
        cases = load_testcases(TESTCASE_DIR / f"{name}.jsonl")
        assert len(cases) == count, name
        assert all(c.layout == layout and c.object_set == object_set for c in cases)
        assert all(n - 3 <= len(c.objects) <= n for c in cases), name
        if object_set == "novel":  # test split only, but the seen-object sets: the pool
            ids = {int(o.kind.split(":")[1]) for c in cases for o in c.objects}
            assert ids <= set(NOVEL_SPLITS[NOVEL_SPLIT_OF.get(name, "test")]), name
    # the pool is part of the train split, never of the test split
    assert set(NOVEL_POOL_IDS) <= set(NOVEL_TRAIN_IDS) and not set(NOVEL_POOL_IDS) & set(NOVEL_TEST_IDS)


def test_committed_case_reproduces_from_its_seed():
    case = load_testcases(TESTCASE_DIR / "singulation-6.jsonl")[3]
    again = generate(case.layout, 6, case.seed, case.object_set)
    np.testing.assert_allclose(positions(again), positions(case), atol=1e-6)


@pytest.mark.parametrize("name", ["singulation-6", "segmentation-toy-18"])
def test_loaded_case_starts_at_rest(name):
    case = load_testcases(TESTCASE_DIR / f"{name}.jsonl")[0]
    env = SagEnv(EnvConfig(segmenter="ground-truth"), seed=0)
    try:
        obs = env.reset(Stage.SINGULATION, case)
        np.testing.assert_allclose(obs.object_poses[:, :3], positions(case)[:, :3], atol=2e-3)
        assert obs.features.n == len(case.objects)
    finally:
        env.close()
