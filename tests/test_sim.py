"""The simulation against its own ground truth: camera, projection, segmenters,
primitives, episode rules and the FramePair."""

import sys
import types

import numpy as np
import pytest

from sag.sections.env import WORKSPACE, EnvConfig
from actors.sim.env import SagEnv
from actors.sim.objects import TOY_KINDS, ObjectSpec
from actors.sim.policies import HeuristicPolicy, RandomPolicy
from actors.sim.segmentation import separated
from actors.sim.testcases import TestCase
from sag.types import Action, Stage

RES = 0.002
CUBE = 0.03


def cubes(xy, size=CUBE):
    return TestCase(
        "hand",
        objects=[
            ObjectSpec("cube", (size,) * 3, (0.2, 0.6, 0.3), (x, y, size / 2 + 1e-4), (0, 0, 0, 1)) for x, y in xy
        ],
    )


def pixel(x, y):
    (x0, _), (y0, _), _ = WORKSPACE
    return int(round((y - y0) / RES - 0.5)), int(round((x - x0) / RES - 0.5))


@pytest.fixture(scope="module")
def gt_env():
    e = SagEnv(EnvConfig(segmenter="ground-truth", layout="scattered", num_objects=6), seed=3)
    yield e
    e.close()


def test_observation_matches_simulator(gt_env):
    obs = gt_env.reset(Stage.GRASPING)
    c = gt_env.client
    assert len(obs.object_ids) == 6 and obs.rgb.shape == (480, 640, 3)
    for body, pose in zip(obs.object_ids, obs.object_poses):
        pos, orn = c.getBasePositionAndOrientation(int(body))
        np.testing.assert_allclose(pose, [*pos, *orn], atol=1e-6)
        top = c.getAABB(int(body))[1][2]
        u, v = gt_env.camera.world_to_pixel(np.array([pos[0], pos[1], top]))
        assert obs.seg[int(v), int(u)] == body  # the camera model matches the renderer
        r, col = pixel(pos[0], pos[1])
        assert obs.state.depth[r, col] == pytest.approx(top, abs=0.004)
    # ground-truth hypotheses: one per object, centres near the bodies
    assert obs.features.n == 6
    (x0, _), (y0, _), _ = WORKSPACE
    world = obs.state.centers + [x0, y0]
    d = np.linalg.norm(world[:, None] - obs.object_poses[None, :, :2], axis=-1)
    assert d.min(1).max() < 0.012
    assert obs.primitive == "grasp" and obs.state.cluttered.all()


def test_components_merge_touching_objects():
    env = SagEnv(EnvConfig(), seed=0)
    try:
        obs = env.reset(Stage.SINGULATION, cubes([(-0.5, 0.0), (-0.5 + CUBE + 0.001, 0.0), (-0.4, 0.12)]))
        assert obs.features.n == 2  # the touching pair is one component
        assert obs.state.labels.max() == 2 and set(np.unique(obs.state.mask)) == {0, 1}
        big = obs.state.labels == obs.features.most_cluttered + 1
        np.testing.assert_array_equal(obs.state.cluttered, big.astype(np.uint8))
    finally:
        env.close()


def test_separated_h_t_cuts_a_gap_where_two_hypotheses_meet():
    labels = np.zeros((12, 16), np.int16)
    labels[2:10, 1:7], labels[2:10, 7:13] = 1, 2  # two masks side by side, touching at columns 6|7
    h = separated(labels, 2)
    np.testing.assert_array_equal(h[2:10, 5:9], 0)  # 2 pixels cut on each side of the boundary
    np.testing.assert_array_equal(h[2:10, 1:5], 1)  # no cut against the background
    np.testing.assert_array_equal(h[2:10, 9:13], 1)
    assert h[labels == 0].sum() == 0
    # in the env: the simulator's masks of two touching cubes, as h_t
    env = SagEnv(EnvConfig(segmenter="ground-truth", mask_h="separated"), seed=0)
    try:
        obs = env.reset(Stage.SINGULATION, cubes([(-0.5, 0.0), (-0.5 + CUBE + 0.001, 0.0), (-0.4, 0.12)]))
        st = obs.state
        assert st.labels.max() == 3 and (st.mask <= (st.labels > 0)).all()
        np.testing.assert_array_equal(st.mask, separated(st.labels, 2))
        assert 0 < (st.labels > 0).sum() - st.mask.sum() < 0.3 * st.mask.sum()
    finally:
        env.close()
    with pytest.raises(ValueError, match="mask_h"):
        EnvConfig(mask_h="edges")
    with pytest.raises(ValueError, match="mask_gap_px"):
        EnvConfig(mask_gap_px=0)


def test_corruption():
    tc = cubes([(-0.55, 0.0), (-0.55 + CUBE + 0.002, 0.0), (-0.4, 0.1)])
    counts = {}
    for name, kw in {"merge": dict(merge_prob=1.0), "split": dict(split_prob=1.0), "drop": dict(drop_prob=1.0)}.items():
        env = SagEnv(EnvConfig(segmenter="ground-truth", min_mask_pixels=5, **kw), seed=0)
        counts[name] = env.reset(Stage.SINGULATION, tc).features.n
        env.close()
    assert counts == {"merge": 2, "split": 6, "drop": 0}


def test_maskrcnn_masks_are_projected(monkeypatch):
    fake = types.ModuleType("sag.maskrcnn")

    class Predictor:
        def predict_with_scores(self, rgb):
            return np.stack([rgb[..., 1] > 120, np.zeros(rgb.shape[:2], bool)]), np.array([0.9, 0.8])

    def load_segmenter(path):
        assert path == "ckpt.pt"
        return Predictor()

    fake.load_segmenter = load_segmenter
    monkeypatch.setitem(sys.modules, "sag.maskrcnn", fake)
    env = SagEnv(EnvConfig(segmenter="maskrcnn", segmenter_checkpoint="ckpt.pt"), seed=0)
    try:
        obs = env.reset(Stage.SINGULATION, cubes([(-0.5, 0.0)]))  # green-ish cube
        assert obs.features.n == 1
        (x0, _), (y0, _), _ = WORKSPACE
        np.testing.assert_allclose(obs.state.centers[0] + [x0, y0], [-0.5, 0.0], atol=0.004)
    finally:
        env.close()


def test_instances_are_painted_best_first_and_duplicates_dropped():
    """The Mask R-CNN's overlapping masks -> one label image: the higher score keeps the pixels
    two masks share, a mask mostly inside a better one (half of a long block) is dropped, and one
    that overlaps a little keeps its own pixels."""
    from actors.sim.segmentation import paint_instances

    whole = np.zeros((4, 10), bool)
    whole[1:3, 0:8] = True  # a long block
    half = np.zeros_like(whole)
    half[1:3, 4:8] = True  # its right half, detected again
    other = np.zeros_like(whole)
    other[0:4, 7:10] = True  # a neighbour that touches it
    labels = paint_instances(np.stack([half, whole, other]), np.array([0.6, 0.9, 0.7]))
    assert sorted(np.unique(labels).tolist()) == [0, 1, 2]  # the half is gone
    assert (labels[whole] == 1).all()  # the best mask holds every pixel of its own
    assert (labels[other & ~whole] == 2).all() and (labels == 2).sum() == (other & ~whole).sum()
    # best first whatever the order: the half first, scored higher, claims its pixels and the whole
    # (8 of 16 pixels left, exactly the overlap share) stays as a second instance
    flipped = paint_instances(np.stack([half, whole]), np.array([0.95, 0.9]))
    assert (flipped[half] == 1).all() and (flipped[whole & ~half] == 2).all()
    assert paint_instances(np.zeros((0, 4, 10), bool), np.zeros(0)).max() == 0


def test_grasp_lifts_and_removes_an_isolated_cube():
    env = SagEnv(EnvConfig(segmenter="ground-truth"), seed=0)
    try:
        obs = env.reset(Stage.GRASPING, cubes([(-0.5, 0.05)]))
        body = int(obs.object_ids[0])
        miss = env.step(Action("grasp", *pixel(-0.35, -0.15), 0))
        assert not miss.success and miss.reward == 0.0
        r, c = pixel(-0.5, 0.05)
        res = env.step(Action("grasp", r, c, 0))
        assert res.success and res.reward == 1.5 and res.info["grasped_ids"] == [body]
        assert res.done and res.info["done_reason"] == "workspace-empty"
        pair = res.frame_pair
        assert pair.success and pair.gt_poses_after[0, 2] > 0.05  # pose when lifted
        assert body not in pair.gt_seg_after and body in pair.gt_seg_before
    finally:
        env.close()


def test_frame_pair_and_out_of_workspace(gt_env):
    (x0, _), _, _ = WORKSPACE
    obs = gt_env.reset(Stage.SINGULATION, cubes([(x0 + 0.03, 0.0), (-0.45, 0.1)]))
    ids = obs.object_ids.copy()
    gt_env.timings.clear()
    res = gt_env.step(Action("push", *pixel(x0 + 0.08, 0.0), 8))  # towards -x, off the edge
    assert res.info["out_of_workspace_ids"] == [int(ids[0])]
    assert list(res.observation.object_ids) == [int(ids[1])]
    pair = res.frame_pair
    np.testing.assert_array_equal(pair.gt_ids, ids)
    np.testing.assert_allclose(pair.gt_poses_before, obs.object_poses, atol=1e-6)
    pos, orn = gt_env.client.getBasePositionAndOrientation(int(ids[1]))
    np.testing.assert_allclose(pair.gt_poses_after[1], [*pos, *orn], atol=1e-6)
    assert pair.gt_poses_after[0, 0] < x0  # last pose of the removed cube
    np.testing.assert_array_equal(pair.gt_seg_before, obs.seg)
    np.testing.assert_array_equal(pair.rgb_after, res.observation.rgb)
    assert pair.density == obs.features.density and pair.rgb_before.shape == (480, 640, 3)
    u, v = pair.action_px
    assert 0 <= u < 640 and 0 <= v < 480 and pair.intrinsics[0, 0] == pytest.approx(618.62)
    assert pair.frame_id == f"sim-{gt_env.episode}-0"
    assert all(gt_env.timings[k] > 0 for k in ("physics", "render", "projection", "segmentation", "total"))


def test_stage_three_switches_to_grasp_and_rejects_wrong_primitive():
    env = SagEnv(EnvConfig(segmenter="ground-truth", max_pushes=2), seed=0)
    try:
        obs = env.reset(Stage.COORDINATION, cubes([(-0.5, 0.0), (-0.5 + CUBE + 0.002, 0.0)]))
        assert obs.primitive == "push" and obs.features.density == 1.0
        with pytest.raises(ValueError):
            env.step(Action("grasp", 100, 100, 0))
        far = pixel(-0.35, -0.15)
        obs = env.step(Action("push", *far, 0)).observation
        obs = env.step(Action("push", *far, 0)).observation
        assert obs.primitive == "grasp" and obs.state.cluttered.all()  # max pushes reached
        obs = env.step(Action("grasp", *far, 0)).observation
        assert obs.primitive == "push"  # the push counter restarts after a grasp
    finally:
        env.close()


def test_vpg_primitive_choice_leaves_push_or_grasp_to_the_policy():
    env = SagEnv(EnvConfig(segmenter="ground-truth", primitive_choice="policy", max_pushes=1), seed=0)
    try:
        obs = env.reset(Stage.COORDINATION, cubes([(-0.5, 0.0), (-0.5 + CUBE + 0.002, 0.0)]))
        assert obs.primitive == "any"  # d(G) = 1 here: SaG's rule would ask for a push
        far = pixel(-0.35, -0.15)
        obs = env.step(Action("grasp", *far, 0)).observation
        assert obs.primitive == "any"
        obs = env.step(Action("push", *far, 0)).observation
        obs = env.step(Action("push", *far, 0)).observation
        assert obs.primitive == "any"  # no max-pushes switch either: the policy decides
        with pytest.raises(ValueError, match="push or a grasp"):
            env.step(Action("any", *far, 0))
        assert env.reset(Stage.SINGULATION).primitive == "push"  # Stages I and II are unchanged
    finally:
        env.close()


@pytest.mark.parametrize("object_set,layout", [("toy-blocks", "pile"), ("novel", "random")])
def test_policies_run_episodes(object_set, layout):
    env = SagEnv(EnvConfig(object_set=object_set, layout=layout, num_objects=8), seed=5)
    rng = np.random.default_rng(0)
    try:
        for stage, policy in [(Stage.COORDINATION, HeuristicPolicy()), (Stage.GRASPING, RandomPolicy())]:
            obs = env.reset(stage)
            for _ in range(3):
                res = env.step(policy.act(obs, stage, rng))
                assert res.info["sim_steps"] <= 3 * env.cfg.motion_steps + 200 + env.cfg.settle_steps
                obs = res.observation
                if res.done:
                    break
    finally:
        env.close()


def test_same_seed_same_reset():
    cfg = EnvConfig(layout="pile", num_objects=10)
    a, b = SagEnv(cfg, seed=11), SagEnv(cfg, seed=11)
    try:
        pa, pb = a.reset(Stage.SINGULATION).object_poses, b.reset(Stage.SINGULATION).object_poses
        np.testing.assert_allclose(pa, pb, atol=1e-6)
        kinds = {s.kind for s in a.object_specs()}
        assert kinds <= set(TOY_KINDS)
    finally:
        a.close(), b.close()


def test_singulation_success_is_ground_truth(gt_env):
    gt_env.reset(Stage.SINGULATION, cubes([(-0.5, 0.0), (-0.43, 0.0)]))
    assert gt_env.singulation_success(0.06) and not gt_env.singulation_success(0.08)
