"""Mask generation on a real PyBullet pair, the pipeline, carry-forward, per-stage time."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pybullet as pb
import pytest
import torch

from labeler.carry import CarryState, mask_iou
from labeler.classifier import MotionClassifier
from sag.sections.labeler import LabelerConfig
from labeler.flow import compute_flow
from labeler.masks import generate_mask
from labeler.pipeline import frame_difference_mask, label_pair, mask_best_iou_vs_gt, mask_iou_vs_gt
from sag.types import Action, FramePair

torch.set_num_threads(1)
W, H, FOV, NEAR, FAR = 640, 480, 45.0, 0.01, 2.0
CAM = (-0.5, 0.0, 0.7)
CELLS = [(-0.62, -0.12), (-0.62, 0.1), (-0.45, -0.05), (-0.38, 0.13), (-0.36, -0.14)]


def _render(cid: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    view = pb.computeViewMatrix(CAM, (-0.5, 0.0, 0.0), (1.0, 0.0, 0.0), physicsClientId=cid)
    proj = pb.computeProjectionMatrixFOV(FOV, W / H, NEAR, FAR, physicsClientId=cid)
    _, _, rgba, zbuf, seg = pb.getCameraImage(W, H, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=cid)
    rgb = np.asarray(rgba, np.uint8).reshape(H, W, 4)[..., :3].copy()
    z = np.asarray(zbuf, np.float32).reshape(H, W)
    depth = (FAR * NEAR / (FAR - (FAR - NEAR) * z)).astype(np.float32)
    return rgb, depth, np.asarray(seg, np.int32).reshape(H, W)


def _box(cid: int, half, pos, yaw: float, rgba) -> int:
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=cid)
    return pb.createMultiBody(
        0.1, col, vis, basePosition=pos, physicsClientId=cid, baseOrientation=pb.getQuaternionFromEuler([0, 0, yaw])
    )


class Scene:
    """A table and five boxes seen from (-0.5, 0, 0.7) straight down; moves boxes."""

    def __init__(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.cid = pb.connect(pb.DIRECT)
        _box(self.cid, [0.4, 0.4, 0.01], [-0.5, 0, -0.01], 0.0, [0.55, 0.5, 0.45, 1])
        self.ids, self.halves = [], []
        for cx, cy in CELLS:
            half = [rng.uniform(0.02, 0.03), rng.uniform(0.02, 0.03), 0.02]
            self.halves.append(half)
            pos = [cx + rng.uniform(-0.02, 0.02), cy + rng.uniform(-0.02, 0.02), 0.02]
            rgba = list(rng.uniform(0.1, 0.95, 3)) + [1]
            self.ids.append(_box(self.cid, half, pos, rng.uniform(0, np.pi), rgba))
        self.step = 0
        self.frame = self._capture()

    def _capture(self):
        rgb, depth, seg = _render(self.cid)
        poses = [
            list(p) + list(q)
            for p, q in (pb.getBasePositionAndOrientation(b, physicsClientId=self.cid) for b in self.ids)
        ]
        return rgb, depth, seg, np.asarray(poses, np.float32)

    def move(self, moves: dict[int, tuple[float, float]], primitive: str = "push") -> FramePair:
        """Shift boxes (index -> dx, dy in metres) and return the before/after pair."""
        rgb0, d0, s0, p0 = self.frame
        first = next(iter(moves))
        for i, (dx, dy) in moves.items():
            p, q = pb.getBasePositionAndOrientation(self.ids[i], physicsClientId=self.cid)
            pb.resetBasePositionAndOrientation(self.ids[i], [p[0] + dx, p[1] + dy, p[2]], q, physicsClientId=self.cid)
        self.frame = self._capture()
        rgb1, d1, s1, p1 = self.frame
        ys, xs = np.nonzero(s0 == self.ids[first])
        f = H / (2 * math.tan(math.radians(FOV) / 2))
        k = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], np.float32)
        self.step += 1
        return FramePair(
            f"a-0-{self.step - 1}",
            "a",
            0,
            self.step - 1,
            Action(primitive, 0, 0, 0),
            primitive == "grasp",
            rgb0,
            rgb1,
            d0,
            d1,
            0.4,
            0.1,
            0.01,
            0.3,
            np.array([xs.mean() - 30, ys.mean()], np.float32),
            k,
            np.eye(4, dtype=np.float32),
            np.asarray(self.ids, np.int32),
            p0,
            p1,
            s0,
            s1,
        )

    def remove(self, index: int) -> FramePair:
        """A successful grasp: lift box ``index`` out of view."""
        pair = self.move({index: (0.0, 0.0)}, "grasp")
        p, q = pb.getBasePositionAndOrientation(self.ids[index], physicsClientId=self.cid)
        pb.resetBasePositionAndOrientation(self.ids[index], [p[0], p[1] + 3.0, p[2]], q, physicsClientId=self.cid)
        rgb1, d1, s1, p1 = self.frame = self._capture()
        pair.rgb_after, pair.depth_after, pair.gt_seg_after, pair.gt_poses_after = rgb1, d1, s1, p1
        ys, xs = np.nonzero(pair.gt_seg_before == self.ids[index])
        pair.action_px = np.array([xs.mean(), ys.mean()], np.float32)
        return pair

    def close(self) -> None:
        pb.disconnect(self.cid)


@pytest.fixture
def scene():
    s = Scene(seed=1)
    yield s
    s.close()


@pytest.mark.parametrize("push_label", ["motion", "ncut"])
@pytest.mark.parametrize("move", [(0.03, 0.01), (0.0, 0.03), (0.02, -0.02)])
def test_push_mask_matches_simulator_mask(scene, move, push_label):
    pair = scene.move({0: move})
    result = label_pair(pair, None, LabelerConfig(push_label=push_label))
    assert result.accepted, result.reason
    assert result.sources == ["push"] and math.isnan(result.probability)
    assert mask_iou_vs_gt(pair, result.masks[0]) > 0.8
    # the SBI frame-difference baseline covers old and new place: clearly worse here
    assert mask_iou_vs_gt(pair, frame_difference_mask(pair)) < mask_iou_vs_gt(pair, result.masks[0])


@pytest.mark.parametrize("push_label,why", [("motion", "0 changed pixels"), ("ncut", "constraints")])
def test_static_pair_gives_no_mask(scene, push_label, why):
    pair = scene.move({0: (0.0, 0.0)})
    result = label_pair(pair, None, LabelerConfig(push_label=push_label))
    assert not result.accepted and result.masks == []
    assert why in result.reason


def test_action_far_from_the_moved_box_gives_no_mask(scene):
    pair = scene.move({0: (0.03, 0.0)})
    pair.action_px = np.array([630.0, 470.0], np.float32)
    res = generate_mask(pair, compute_flow(pair.rgb_before, pair.rgb_after), LabelerConfig(push_label="ncut"))
    assert res.mask is None and "'far': 1" in res.reason


def test_motion_cues_take_the_moved_box_nearest_the_action(scene):
    """push_label = motion: two boxes moved; the mask is the one whose changed pixels lie
    nearest the push, grown over its own colour (not the other box)."""
    pair = scene.move({0: (0.03, 0.0), 2: (0.0, 0.03)})
    pair.action_px = np.asarray(np.argwhere(pair.gt_seg_before == scene.ids[2]).mean(0)[::-1], np.float32)
    res = generate_mask(pair, compute_flow(pair.rgb_before, pair.rgb_after), LabelerConfig(push_label="motion"))
    assert res.mask is not None, res.reason
    box2 = pair.gt_seg_before == scene.ids[2]
    inter = (res.mask & box2).sum()
    assert inter / (res.mask | box2).sum() > 0.8
    assert (res.mask & (pair.gt_seg_before == scene.ids[0])).sum() == 0
    # scored against the object it overlaps best: that box, whichever moved most
    assert mask_best_iou_vs_gt(pair, res.mask) == pytest.approx(inter / (res.mask | box2).sum())
    assert mask_best_iou_vs_gt(pair, pair.gt_seg_before == scene.ids[0]) == 1.0
    assert mask_best_iou_vs_gt(pair, np.zeros_like(box2)) == 0.0 == mask_best_iou_vs_gt(pair, None)


def test_grasp_mask_is_the_removed_box(scene):
    pair = scene.remove(2)
    result = label_pair(pair, None, LabelerConfig())
    assert result.accepted and result.sources == ["grasp"], result.reason
    assert mask_iou_vs_gt(pair, result.masks[0]) > 0.9
    pair.success = False
    assert not label_pair(pair, None, LabelerConfig()).accepted


def test_classifier_rejection_is_recorded(scene):
    pair = scene.move({0: (0.04, 0.0)})
    torch.manual_seed(0)
    clf = MotionClassifier()
    cfg = LabelerConfig(classifier_threshold=1.0)  # nothing reaches probability 1
    result = label_pair(pair, clf, cfg)
    assert not result.accepted and result.masks == []
    assert 0.0 < result.probability < 1.0 and result.reason.startswith("classifier")
    accepted = label_pair(pair, clf, LabelerConfig(classifier_threshold=0.0))
    assert accepted.accepted and accepted.timings["classifier"] > 0


def test_carry_forward_over_a_real_episode(scene):
    cfg = LabelerConfig()
    state = CarryState(cfg.carry_flow_threshold_px, cfg.carry_max_moving_fraction, cfg.carry_max_age)
    first = scene.move({0: (0.04, 0.0)})  # step 0: box 0 moves
    r0 = label_pair(first, None, cfg, state)
    assert r0.sources == ["push"]
    second = scene.move({2: (0.0, 0.04)})  # step 1: box 2 moves, box 0 still
    r1 = label_pair(second, None, cfg, state)
    assert r1.sources == ["push", "carried"], r1.reason
    box0 = second.gt_seg_before == scene.ids[0]
    assert mask_iou(r1.masks[1], box0) > 0.75  # box 0 at its new place in I_1
    assert mask_iou_vs_gt(second, r1.masks[0]) > 0.8
    third = scene.move({0: (-0.04, 0.0)})  # step 2: box 0 moves again
    r2 = label_pair(third, None, cfg, state)
    assert r2.sources == ["push", "carried"]  # box 2 carried, box 0 new
    assert mask_iou(r2.masks[1], third.gt_seg_before == scene.ids[2]) > 0.75
    assert mask_iou_vs_gt(third, r2.masks[0]) > 0.8
    held = state.current(("a", "", 0), 3)  # (actor, incarnation, episode)
    assert len(held) == 2 and {h.origin for h in held} == {"a-0-1", "a-0-2"}


def test_every_stage_is_timed(scene):
    """The stages report their timings (speed itself is `sag bench labeler`'s job, not a test's)."""
    pair = scene.move({0: (0.04, 0.01)})
    cfg = LabelerConfig()
    label_pair(pair, MotionClassifier(), cfg)  # warm-up
    runs = [label_pair(pair, MotionClassifier(), LabelerConfig(classifier_threshold=0.0)) for _ in range(3)]
    ms = {k: 1000 * float(np.median([r.timings[k] for r in runs])) for k in runs[0].timings}
    print("per-stage ms:", {k: round(v, 1) for k, v in ms.items()})
    assert all(r.accepted for r in runs)
    assert {"flow", "classifier", "cut", "post", "total"} <= set(ms)
    assert ms["total"] >= ms["flow"] + ms["cut"]


def test_carry_state_logic():
    state = CarryState(flow_threshold_px=1.0, max_moving_fraction=0.1, max_age=2)
    key = ("b", 3)
    a = np.zeros((10, 10), bool)
    a[2:5, 2:5] = True
    b = np.zeros((10, 10), bool)
    b[6:9, 6:9] = True
    still = np.zeros((10, 10, 2), np.float32)
    assert state.current(key, 0) == []
    assert state.advance(key, 0, still, [a], "b-3-0") == (0, 0)
    assert [h.origin for h in state.current(key, 1)] == ["b-3-0"]
    assert state.current(key, 2) == []  # a step gap: nothing vouched for
    moving = still.copy()
    moving[2:5, 2:5, 0] = 3.0  # flow appears inside a
    assert state.advance(key, 1, moving, [b], "b-3-1") == (0, 1)
    assert [h.origin for h in state.current(key, 2)] == ["b-3-1"]
    state.advance(key, 2, still, [], "b-3-2")
    state.advance(key, 3, still, [], "b-3-3")
    assert state.current(key, 4)[0].age == 2
    assert state.advance(key, 4, still, [], "b-3-4") == (0, 1)  # too old
    state.advance(key, 5, still, [a], "b-3-5")
    assert state.advance(key, 6, still, [a.copy()], "b-3-6") == (0, 1)  # duplicate replaced
    state.advance(("b", 4), 0, still, [b], "b-4-0")  # next episode of the actor
    assert state.current(key, 7) == [] and len(state.current(("b", 4), 1)) == 1


def test_adjacent_pairs_and_ncut_split_touching_motions():
    from labeler.ncut import adjacent_pairs, ncut_segments, superpixels

    labels = np.array([[1, 1, 2], [3, 0, 2]])
    assert adjacent_pairs(labels).tolist() == [[1, 2], [1, 3]]
    cfg = LabelerConfig(n_superpixels=40)
    rgb = np.full((40, 60, 3), 120, np.uint8)
    fg = np.zeros((40, 60), bool)
    fg[5:35, 5:55] = True  # one foreground blob: two touching objects
    flow = np.zeros((40, 60, 2), np.float32)
    flow[:, :30, 0] = 12.0  # left one moves 12 px, right one is still
    seg = ncut_segments(superpixels(flow, rgb, fg, cfg), flow, cfg)
    assert (seg[~fg] == -1).all()
    left, right = seg[10:30, 8:25], seg[10:30, 35:52]
    assert len(np.unique(left)) == 1 and len(np.unique(right)) == 1
    assert left[0, 0] != right[0, 0]
    still = ncut_segments(superpixels(flow * 0, rgb, fg, cfg), flow * 0, cfg)
    assert len(np.unique(still[fg])) == 1  # one coherent motion: not cut


def test_push_into_a_touching_box(scene):
    p, q = pb.getBasePositionAndOrientation(scene.ids[2], physicsClientId=scene.cid)
    other = scene.ids[1]
    gap = scene.halves[2][1] + scene.halves[1][1] + 0.001  # side by side along local y
    rot = np.asarray(pb.getMatrixFromQuaternion(q)).reshape(3, 3)
    pos = np.asarray(p) + rot @ np.array([0.0, gap, 0.0])
    pb.resetBasePositionAndOrientation(other, pos.tolist(), q, physicsClientId=scene.cid)
    scene.frame = scene._capture()
    both = np.isin(scene.frame[2], [other, scene.ids[2]]).astype(np.uint8)
    assert cv2.connectedComponents(cv2.dilate(both, np.ones((3, 3), np.uint8)))[0] == 2
    pair = scene.move({2: (-0.03, -0.01)})
    for push_label in ("motion", "ncut", "rigid"):
        result = label_pair(pair, None, LabelerConfig(push_label=push_label))
        assert result.accepted, (push_label, result.reason)
        assert mask_iou_vs_gt(pair, result.masks[0]) > 0.8, push_label
        leak = (result.masks[0] & (pair.gt_seg_before == other)).sum()
        assert leak < 0.1 * result.masks[0].sum(), (push_label, leak)


def test_unlabelled_objects_are_the_other_boxes(scene):
    """The region fine-tuning ignores: every box the label does not cover (the four unmoved
    ones, checked against the simulator's segmentation), not the labelled box, not the table."""
    from labeler.masks import unlabelled_objects

    pair = scene.move({0: (0.04, 0.01)})
    result = label_pair(pair, None, LabelerConfig())
    assert result.accepted, result.reason
    rest = unlabelled_objects(pair, result.masks, LabelerConfig())
    seg = pair.gt_seg_before
    for i, body in enumerate(scene.ids):
        inside = rest[seg == body].mean()
        assert inside < 0.05 if i == 0 else inside > 0.8, (i, inside)
    table = ~np.isin(seg, scene.ids)
    assert rest[table].mean() < 0.01


@pytest.mark.parametrize("move,turn_deg", [((0.04, 0.01), 0.0), ((0.0, 0.05), 0.0), ((0.03, -0.03), 20.0)])
def test_rigid_mask_is_the_box_that_moved_and_turned(scene, move, turn_deg):
    """push_label = rigid: the box's planar motion is found (shift and turn), and the mask is the
    box in I_t, whatever it still covers after the push; a nudge shorter than rigid_min_shift_m
    and a static pair give no label, each with its reason."""
    from labeler.masks import motion_seed
    from labeler.rigid import rigid_motion_mask

    p, q = pb.getBasePositionAndOrientation(scene.ids[0], physicsClientId=scene.cid)
    pair = scene.move({0: move})
    yaw = pb.getEulerFromQuaternion(q)[2] + math.radians(turn_deg)
    p2, _ = pb.getBasePositionAndOrientation(scene.ids[0], physicsClientId=scene.cid)
    pb.resetBasePositionAndOrientation(
        scene.ids[0], p2, pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=scene.cid
    )
    rgb1, d1, s1, p1 = scene.frame = scene._capture()
    pair.rgb_after, pair.depth_after, pair.gt_seg_after, pair.gt_poses_after = rgb1, d1, s1, p1
    cfg = LabelerConfig(push_label="rigid")
    result = label_pair(pair, None, cfg)
    assert result.accepted, result.reason
    assert (
        mask_iou_vs_gt(pair, result.masks[0]) > 0.8
    )  # as the other push labels: the side faces near the table are not foreground
    fg, _, seed = motion_seed(pair, cfg)
    _, _, fig = rigid_motion_mask(pair, fg, seed, cfg)
    assert abs(fig["t_m"] - math.hypot(*move)) < 0.015  # the turn about the seed's centre adds a little
    assert abs(abs(fig["theta_deg"]) - turn_deg) < 4.0 and fig["fit"] > 0.8


def test_rigid_mask_refuses_a_nudge_and_a_static_pair(scene):
    pair = scene.move({0: (0.015, 0.0)})
    result = label_pair(pair, None, LabelerConfig(push_label="rigid"))
    assert not result.accepted and "less than the minimum" in result.reason
    pair = scene.move({0: (0.0, 0.0)})
    result = label_pair(pair, None, LabelerConfig(push_label="rigid"))
    assert not result.accepted and "0 changed pixels" in result.reason
