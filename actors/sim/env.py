"""SagEnv: the SaG tabletop in one PyBullet client (paper sections 4.2, 5.1).

Usage::

    env = SagEnv(EnvConfig(), seed=0)
    obs = env.reset(Stage.SINGULATION)
    while True:
        result = env.step(policy.act(obs, Stage.SINGULATION, rng))
        obs = result.observation
        if result.done:
            obs = env.reset(Stage.SINGULATION)

Stages: I pushes only from packed starts; II grasps only from scattered starts; III
pushes while d(G) > 0 and fewer than ``max_pushes`` pushes since the last grasp (the
counter restarts after every grasp), then grasps; with ``env.primitive_choice: policy`` (VPG)
Stage III leaves the choice to the policy at every step. ``Observation.primitive`` says which
primitive the next step must use (``any``: either); ``step`` rejects any other. One render per step: the
after-image becomes the next before-image.

Done rules, in this order: an object left the workspace or fell off the table
(``object-lost``: nothing else is ever removed but a grasped object; the push that lost it is
paid :data:`~actors.sim.rewards.LOST_OBJECT_REWARD`, whatever the push reward); no objects left; fewer than
``min_occupied_pixels`` heightmap pixels above 2 cm (VPG); Stage I only: singulated by the
paper's test at ``singulation_done_p`` (:meth:`SagEnv.singulation_success`: every object of the
start still on the table) or ``max_pushes`` pushes; the step limit; ``max_no_change`` steps in
a row that changed nothing (VPG).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
import pybullet as p
from pybullet_utils import bullet_client

from actors.sim import scene
from actors.sim.camera import Camera, Frame
from sag.sections.env import WORKSPACE, EnvConfig
from actors.sim.gripper import FINGER_TIP_BELOW, Gripper
from actors.sim.objects import ObjectSpec, sample_spec
from actors.sim.observe import Observer
from actors.sim.physics import Physics
from actors.sim.primitives import PrimitiveResult, grasp, push
from actors.sim.rewards import grasp_reward, passes_mask, push_reward, vpg_push_reward
from actors.sim.testcases import TestCase
from sag.change import scene_changed
from sag.clutter import clutter_features
from sag.types import ANY, GRASP, PRIMITIVES, PUSH, Action, ClutterFeatures, FramePair, Stage, State


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Send file descriptor 1 to /dev/null for the block (C-level prints included)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (captured): nothing to hide
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


APPROACH_CLEARANCE = 0.05


@dataclass
class Observation:
    """What the actor sees before a step (plus the simulator's ground truth).

    Attributes:
        state: s_t as heightmaps.
        features: clutter features of the hypotheses (p = ``cluster_threshold``).
        border_occupancy: r_b of the most cluttered hypothesis mask (0 if none).
        rgb, depth: camera images ``(480, 640, 3)`` uint8 and ``(480, 640)`` float32 (m).
        seg: ``(480, 640)`` int32 simulator segmentation buffer (ground truth).
        object_ids: ``(n,)`` int32 body ids of the objects in the scene.
        object_poses: ``(n, 7)`` float32 position + quaternion (xyzw).
        threshold: the edge threshold p (m) of ``features`` and m_t (``env.cluster_ladder``).
        primitive: the primitive the next step must use (``"push"`` or ``"grasp"``).
    """

    state: State
    features: ClutterFeatures
    border_occupancy: float
    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray
    object_ids: np.ndarray
    object_poses: np.ndarray
    threshold: float
    primitive: str = PUSH


@dataclass
class StepResult:
    """The outcome of one primitive.

    Attributes:
        observation: the observation after the step.
        reward: R_p or R_g.
        done: the episode ended (see ``info['done_reason']``).
        success: a grasp lifted an object (False for pushes).
        frame_pair: the frames and ground truth before and after, for the labeler.
        info: ``reward_case``, ``moved_ids``, ``out_of_workspace_ids`` (lost by this step),
            ``grasped_ids``, ``double_grasp`` (two or more bodies grasped at once),
            ``changed``, ``blocked``, ``sim_steps``, ``done_reason``,
            ``singulated`` (at ``singulation_done_p``), ``objects_present`` (on the table
            after the step), ``objects_lost`` (in the episode so far).
    """

    observation: Observation
    reward: float
    done: bool
    success: bool
    frame_pair: FramePair
    info: dict = field(default_factory=dict)


class SagEnv:
    """The simulation: objects, camera, gripper, rewards and episode rules."""

    def __init__(self, cfg: EnvConfig, seed: int, actor_id: str = "sim", incarnation: str = ""):
        self.cfg = cfg
        self.actor_id = actor_id
        #: this process's life (an actor's, fresh at every start): frame ids stay unique when a
        #: restarted actor numbers its episodes from 0 again
        self.incarnation = incarnation
        self.rng = np.random.default_rng(seed)
        with _quiet_stdout():  # pybullet's C code prints "argv[0]=" on every connect
            self.client = bullet_client.BulletClient(connection_mode=p.DIRECT)
        self.timings: dict[str, float] = {}
        self.camera = Camera(cfg)
        self.observer = Observer(cfg, self.camera, self.timings)
        self.physics = Physics(self.client, cfg, self.timings)
        self.episode = -1
        self.stage = Stage.SINGULATION
        self.bodies: list[int] = []
        self.lost: list[int] = []  #: objects that left the workspace this episode
        self.grasped = 0  #: objects grasped (and removed) this episode
        self.start_count = 0  #: objects on the table after the reset
        self._obs: Observation | None = None
        self._frame: Frame | None = None
        self._specs: dict[int, ObjectSpec] = {}

    # ----------------------------------------------------------------- episodes
    def reset(self, stage: Stage, testcase: TestCase | None = None, render: bool = True) -> Observation | None:
        """Build a new scene (from ``testcase`` if given) and return its observation.

        ``render=False`` (test-case generation) skips the camera and returns None.
        """
        t0 = time.perf_counter()
        c = self.client
        self.stage = Stage(stage)
        self.episode += 1
        self.steps = self.pushes = self.no_change = 0
        c.resetSimulation()
        c.setGravity(0, 0, -9.8)
        c.setTimeStep(self.cfg.time_step)
        self.table = scene.make_table(c)
        self.gripper = Gripper(c, self.cfg.finger_force, self.cfg.time_step, self.cfg.gripper)
        if testcase is not None:
            specs = testcase.specs()
            bodies = scene.spawn_at_poses(c, specs)
        else:
            specs = [
                sample_spec(self.cfg.object_set, self.cfg.novel_split, self.rng) for _ in range(self.cfg.num_objects)
            ]
            bodies = scene.build_layout(c, specs, self._layout(), self.cfg, self.rng, self.physics)
        self._specs = dict(zip(bodies, specs))
        self.bodies, _ = scene.settle_and_prune(c, self.physics, bodies)
        self.lost, self.grasped, self.start_count = [], 0, len(self.bodies)
        self._obs = self._frame = None
        if render:
            self._render_and_observe()
        self._add("total", t0)
        return self._obs

    def _layout(self) -> str:
        if self.cfg.layout != "auto":
            return self.cfg.layout
        return "scattered" if self.stage == Stage.GRASPING else "packed"

    def _next_primitive(self, features: ClutterFeatures) -> str:
        if self.stage == Stage.SINGULATION:
            return PUSH
        if self.stage == Stage.GRASPING:
            return GRASP
        if self.cfg.primitive_choice == "policy":
            return ANY
        return PUSH if features.density > 0 and self.pushes < self.cfg.max_pushes else GRASP

    def _render_and_observe(self) -> None:
        t0 = time.perf_counter()
        self._frame = self.camera.render(self.client)
        self._add("render", t0)
        ids = np.asarray(self.bodies, np.int32)
        poses = scene.poses(self.client, self.bodies).astype(np.float32)
        ladder = self.cfg.cluster_ladder and self.stage == Stage.SINGULATION
        state, feats, r_b, p = self.observer.observe(self._frame, ids, self.rng, ladder=ladder)
        prim = self._next_primitive(feats)
        if prim == GRASP:
            state.cluttered = np.ones_like(state.cluttered)
        self._obs = Observation(
            state, feats, r_b, self._frame.rgb, self._frame.depth, self._frame.seg, ids, poses, p, prim
        )

    def _add(self, key: str, t0: float) -> None:
        self.timings[key] = self.timings.get(key, 0.0) + time.perf_counter() - t0

    # -------------------------------------------------------------------- steps
    def step(self, action: Action) -> StepResult:
        """Execute ``action`` (which must use ``observation.primitive``)."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        if action.primitive not in PRIMITIVES:
            raise ValueError(f"an action is a push or a grasp, got {action.primitive!r}")
        if self._obs.primitive != ANY and action.primitive != self._obs.primitive:
            raise ValueError(f"stage {self.stage.name} needs a {self._obs.primitive} now, " f"got {action.primitive}")
        t0 = time.perf_counter()
        before, frame_before = self._obs, self._frame
        ids_before = before.object_ids
        poses_before = scene.poses(self.client, self.bodies)
        start, yaw, res = self._execute(action, before)
        out_ids, last_poses = self._prune()
        self.lost.extend(out_ids)
        self.grasped += len(res.grasped)
        last_poses.update(res.last_poses)
        self.steps += 1
        self._render_and_observe()
        after = self._obs
        changed = self._changed(before, after)
        reward, case = self._reward(action, before, after, res, bool(out_ids), changed)
        self.no_change = 0 if changed else self.no_change + 1
        poses_after = self._poses_of(ids_before, last_poses)
        moved = self._moved(ids_before, poses_before, poses_after)
        done, why = self._done(action)
        pair = self._frame_pair(action, bool(res.grasped), before, frame_before, poses_before, poses_after, start)
        info = {
            "reward_case": case,
            "moved_ids": moved,
            "out_of_workspace_ids": out_ids,
            "grasped_ids": list(res.grasped),
            "double_grasp": res.double,
            "changed": changed,
            "blocked": res.blocked,
            "sim_steps": res.steps,
            "done_reason": why,
            "singulated": self.singulation_success(self.cfg.singulation_done_p),
            "objects_present": len(self.bodies),
            "objects_lost": len(self.lost),
        }
        self._add("total", t0)
        return StepResult(after, reward, done, bool(res.grasped), pair, info)

    def _execute(self, action: Action, obs: Observation):
        """Run the primitive; return (start point, yaw, PrimitiveResult)."""
        cfg = self.cfg
        hm = obs.state.depth
        r, col = int(action.row), int(action.col)
        (x0, x1), (y0, y1), _ = WORKSPACE
        xy = np.array([x0 + (col + 0.5) * cfg.heightmap_resolution, y0 + (r + 0.5) * cfg.heightmap_resolution])
        yaw = action.rotation * 2 * np.pi / cfg.num_rotations
        approach = float(hm.max()) + APPROACH_CLEARANCE
        if action.primitive == PUSH:
            k = cfg.push_patch
            local = float(hm[max(r - k, 0) : r + k + 1, max(col - k, 0) : col + k + 1].max())
            # the tool point, so that the fingertips are push_tip_clearance above the patch
            start = np.array([xy[0], xy[1], local + cfg.push_tip_clearance + FINGER_TIP_BELOW])
            d = np.array([np.cos(yaw), np.sin(yaw)])
            end = start.copy()
            end[:2] = np.clip(xy + cfg.push_length * d, [x0, y0], [x1, y1])
            approach = max(approach, start[2] + 0.01)
            self.pushes += 1
            res = push(self.gripper, self.physics, start, end, yaw, approach, self.bodies, cfg)
        else:
            z = max(float(hm[r, col]) - cfg.grasp_depth, cfg.grasp_min_height)
            start = np.array([xy[0], xy[1], z])
            approach = max(approach, z + 0.01)
            res = grasp(self.gripper, self.physics, start, yaw, approach, self.bodies, cfg)
            self.bodies = [b for b in self.bodies if b not in res.grasped]
            if self.stage == Stage.COORDINATION:
                self.pushes = 0
        return start, yaw, res

    def _prune(self) -> tuple[list[int], dict[int, np.ndarray]]:
        """Remove objects that left the workspace; return their ids and last poses."""
        poses = scene.poses(self.client, self.bodies)
        inside = scene.in_workspace(poses[:, :3]) if self.bodies else np.zeros(0, bool)
        out = [b for b, ok in zip(self.bodies, inside) if not ok]
        last = {b: poses[i] for i, b in enumerate(self.bodies) if not inside[i]}
        for b in out:
            self.client.removeBody(b)
        self.bodies = [b for b in self.bodies if b not in out]
        return out, last

    def _poses_of(self, ids: np.ndarray, last: dict[int, np.ndarray]) -> np.ndarray:
        """Poses after the step of ``ids``; removed objects keep their last pose."""
        now = dict(zip(self.bodies, scene.poses(self.client, self.bodies)))
        return np.array([now[b] if b in now else last[b] for b in ids.tolist()]).reshape(-1, 7)

    def _moved(self, ids, before: np.ndarray, after: np.ndarray) -> list[int]:
        if len(ids) == 0:
            return []
        d = np.linalg.norm(after[:, :3] - before[:, :3], axis=1)
        return [int(b) for b, v in zip(ids, d) if v > self.cfg.moved_threshold]

    def _reward(self, action, before, after, res: PrimitiveResult, lost: bool, changed: bool) -> tuple[float, str]:
        if action.primitive == GRASP:
            return grasp_reward(bool(res.grasped)), "grasp-success" if res.grasped else "grasp-fail"
        if self.cfg.push_reward == "vpg":
            return vpg_push_reward(changed, lost=lost)
        a = np.array([action.row, action.col], float)
        end_px = self.observer.world_to_heightmap(res.end[:2])
        after_features = after.features
        if after.threshold != before.threshold:  # the ladder climbed: compare at the p before
            after_features = clutter_features(after.state.centers, before.threshold, self.cfg.most_cluttered_tie)
        return push_reward(
            before.features,
            after_features,
            passes_mask(before.state.labels, a, end_px),
            changed=changed,
            lost=lost,
            density_only=self.cfg.push_reward == "sag-density",
        )

    @staticmethod
    def _changed(before: Observation, after: Observation) -> bool:
        return bool(scene_changed(before.state.depth, after.state.depth))

    def _done(self, action: Action) -> tuple[bool, str]:
        cfg = self.cfg
        if self.lost:
            return True, "object-lost"
        if not self.bodies:
            return True, "workspace-empty"
        if int((self._obs.state.depth > 0.02).sum()) < cfg.min_occupied_pixels:
            return True, "few-occupied-pixels"
        if self.stage == Stage.SINGULATION and self.singulation_success(cfg.singulation_done_p):
            return True, "singulated"
        if self.stage == Stage.SINGULATION and self.pushes >= cfg.max_pushes:
            return True, "max-pushes"
        if self.steps >= cfg.max_steps_per_episode:
            return True, "step-limit"
        if self.no_change >= cfg.max_no_change:
            return True, "no-change"
        return False, ""

    def _frame_pair(self, action, success, before, frame_before, poses_before, poses_after, start) -> FramePair:
        px = self.camera.world_to_pixel(start).astype(np.float32)
        return FramePair(
            frame_id="-".join(
                [
                    self.actor_id,
                    *([self.incarnation] if self.incarnation else []),
                    str(self.episode),
                    str(self.steps - 1),
                ]
            ),
            actor_id=self.actor_id,
            episode=self.episode,
            step=self.steps - 1,
            action=action,
            success=success,
            rgb_before=frame_before.rgb,
            rgb_after=self._frame.rgb,
            depth_before=frame_before.depth,
            depth_after=self._frame.depth,
            density=before.features.density,
            mean_dist=before.features.mean_dist,
            var_dist=before.features.var_dist,
            border_occupancy=before.border_occupancy,
            action_px=px,
            intrinsics=self.camera.intrinsics.copy(),
            cam_pose=self.camera.cam_pose.astype(np.float32),
            gt_ids=before.object_ids.copy(),
            gt_poses_before=poses_before.astype(np.float32),
            gt_poses_after=poses_after.astype(np.float32),
            gt_seg_before=frame_before.seg,
            gt_seg_after=self._frame.seg,
            meta={"stage": int(self.stage), "incarnation": self.incarnation},
        )

    # -------------------------------------------------------------------- misc
    def singulation_success(self, p: float) -> bool:
        """The paper's test on the ground truth, at ``p`` (m).

        Every object of the start is still on the table inside the workspace (none lost; a
        grasped object has left by design, Stage III), every pairwise x-y centre distance is
        above ``p`` and d(G) = 0 at ``p``. A scene with an object lost is never singulated.
        """
        if self.lost or len(self.bodies) + self.grasped < self.start_count:
            return False
        xy = scene.poses(self.client, self.bodies)[:, :2]
        if len(xy) < 2:
            return True
        f = clutter_features(xy, p)
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(len(xy), 1)]
        return bool(f.density == 0 and (d > p).all())

    def lookahead(self, action: Action) -> tuple[np.ndarray, np.ndarray]:
        """Simulate the push ``action`` from the current state, then put everything back.

        Returns the ``(n, 7)`` poses of the objects after it and whether each is still inside
        the workspace (the ground-truth planner of :mod:`actors.sim.oracle`). Nothing is
        rendered, counted or removed; the PyBullet state is saved and restored around it.
        """
        if self._obs is None:
            raise RuntimeError("call reset() before lookahead()")
        if action.primitive != PUSH:
            raise ValueError("lookahead simulates pushes only (a grasp removes bodies)")
        sid = self.client.saveState()
        pushes, bodies = self.pushes, list(self.bodies)
        try:
            self._execute(action, self._obs)
            poses = scene.poses(self.client, bodies)
            inside = scene.in_workspace(poses[:, :3]) if bodies else np.zeros(0, bool)
        finally:
            self.client.restoreState(sid)
            self.client.removeState(sid)
            self.pushes, self.bodies = pushes, bodies
        return poses, inside

    def object_specs(self) -> list[ObjectSpec]:
        """The objects now in the scene with their current poses (for test cases)."""
        out = []
        for b, pose in zip(self.bodies, scene.poses(self.client, self.bodies)):
            s = self._specs[b]
            out.append(
                ObjectSpec(
                    s.kind,
                    tuple(s.size),
                    tuple(s.color),
                    tuple(float(v) for v in pose[:3]),
                    tuple(float(v) for v in pose[3:]),
                )
            )
        return out

    @property
    def observation(self) -> Observation | None:
        """The current observation (after the last reset or step)."""
        return self._obs

    def close(self) -> None:
        """Disconnect the client."""
        try:
            self.client.disconnect()
        except p.error:
            pass
