"""The project's contracts: the data that crosses role boundaries.

Everything here is plain data (numpy arrays and Python scalars) so that
:mod:`sag.wire` can encode it without pickle.  Roles exchange exactly these
types; the wire format is their only serialisation.

Conventions (VPG's, see ``shared/reference/prior-work-facts.md``):

* heightmaps are ``H x W`` = 224 x 224 at 2 mm per pixel, row index = y, column = x
  in the workspace frame, origin at the workspace's (x_min, y_min) corner;
* a rotation index ``r`` in ``0..k-1`` means an end-effector angle of
  ``r * 360 / k`` degrees about the z axis (k = 16: 22.5 degrees);
* heights are metres above the table.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

PUSH = "push"
GRASP = "grasp"
PRIMITIVES = (PUSH, GRASP)
#: ``Observation.primitive`` when the policy picks the primitive (``env.primitive_choice: policy``,
#: VPG); an action is always a push or a grasp
ANY = "any"


class Stage(IntEnum):
    """The paper's three training stages (section 4.2)."""

    SINGULATION = 1  #: Stage I, PushNet only, dense starts
    GRASPING = 2  #: Stage II, GraspNet only (PushNet frozen), scattered starts
    COORDINATION = 3  #: Stage III, push until d(G) = 0 or max pushes, then grasp


@dataclass
class State:
    """The state s_t = (c_t, d_t, h_t, m_t) as orthographic heightmaps.

    Attributes:
        color: c_t, ``(H, W, 3)`` uint8 colour projection.
        depth: d_t, ``(H, W)`` float32 height above the table in metres.
        mask: h_t, ``(H, W)`` uint8 in {0, 1}: the union of the segmentation hypotheses
            (``env.mask_h: separated``: less a gap where two of them meet).
        cluttered: m_t, ``(H, W)`` uint8 in {0, 1}: the most-cluttered mask
            (all ones in the grasping stage).
        labels: ``(H, W)`` int16 instance labels of the hypotheses (0 = none),
            relabelled 1..n; h_t is ``labels > 0`` (or within it, ``separated``).
        centers: ``(n, 2)`` float32 instance centres in metres (workspace frame x, y),
            from the axis-aligned boxes of the components.
    """

    color: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    cluttered: np.ndarray
    labels: np.ndarray
    centers: np.ndarray

    def as_network_input(self) -> np.ndarray:
        """Return the ``(6, H, W)`` float32 tensor the Q-network reads.

        Channels: RGB in [0, 1] (3), height in metres (1), h_t (1), m_t (1).
        """
        rgb = self.color.astype(np.float32).transpose(2, 0, 1) / 255.0
        return np.concatenate(
            [
                rgb,
                self.depth[None].astype(np.float32),
                self.mask[None].astype(np.float32),
                self.cluttered[None].astype(np.float32),
            ],
            axis=0,
        )


@dataclass
class Action:
    """A motion primitive at a heightmap pixel and orientation.

    Attributes:
        primitive: ``"push"`` or ``"grasp"``.
        row: heightmap row (y index).
        col: heightmap column (x index).
        rotation: orientation index in ``0..k-1``.
    """

    primitive: str
    row: int
    col: int
    rotation: int


@dataclass
class ClutterFeatures:
    """The clutter measures of a segmentation (paper section 4.2).

    Attributes:
        n: number of instance centres |V|.
        edges: number of edges |E| of the graph with threshold p.
        density: d(G) = 2|E| / (|V|(|V|-1)); 0 when |V| < 2.
        mean_dist: a_d, mean pairwise centre distance (m); 0 when |V| < 2.
        var_dist: a_var, variance of the pairwise centre distances (m^2); 0 when |V| < 2.
        cov_det: |Sigma| of a 2-D Gaussian fitted to the centres; 0 when |V| < 3.
        most_cluttered: index of the node with the most edges (ties: lowest index), -1 if none.
    """

    n: int
    edges: int
    density: float
    mean_dist: float
    var_dist: float
    cov_det: float
    most_cluttered: int


@dataclass
class Transition:
    """One step of experience, as an actor publishes it.

    Attributes:
        state, action, reward, next_state, done: the usual (s, a, r, s', done).
        stage: the training stage the actor was in.
        weight_version: the Q-network version the actor acted with (-1: not a network).
        actor_id, episode, step: where it came from.
        priority: the actor's initial priority, or None for "running maximum".
        next_q: max Q(s_{t+1}, a') over the stage's heads, computed by the actor when it acted
            on s_{t+1}, with the network of ``weight_version`` (as Ape-X actors compute their
            priorities); None when not computed (a terminal step, a scripted actor). The
            learner's ``target: actor`` bootstraps from it instead of a target network.
        demo: the scripted heuristic chose the action from a plan of its own (not its random
            fallback): a demonstration, which ``learner.demo_margin_weight`` imitates (DQfD's
            large-margin loss).
    """

    state: State
    action: Action
    reward: float
    next_state: State
    done: bool
    stage: int
    weight_version: int
    actor_id: str
    episode: int
    step: int
    priority: float | None = None
    next_q: float | None = None
    demo: bool = False


@dataclass
class FramePair:
    """The frames before and after a primitive, for the labeler (paper section 4.3).

    Attributes:
        frame_id: unique id ``<actor_id>-<incarnation>-<episode>-<step>`` (the incarnation is
            fresh at every start of an actor process; absent outside actors); labels are keyed by it.
        actor_id, episode, step: where it came from.
        action: the primitive executed.
        success: for a grasp, whether it succeeded (False for pushes).
        rgb_before, rgb_after: ``(480, 640, 3)`` uint8 camera images I_t, I_t+1.
        depth_before, depth_after: ``(480, 640)`` float32 camera depth in metres.
        density, mean_dist, var_dist, border_occupancy: the task features d(G), a_d,
            a_var, r_b of the state before the primitive.
        action_px: ``(2,)`` float32 camera pixel (u, v) of the action's start point.
        intrinsics: ``(3, 3)`` float32 camera matrix; ``cam_pose``: ``(4, 4)`` camera-to-world.
        gt_ids: ``(n,)`` int32 simulator body ids of the objects.
        gt_poses_before, gt_poses_after: ``(n, 7)`` float32 position + quaternion (xyzw).
        gt_seg_before: ``(480, 640)`` int32 simulator segmentation buffer before the
            primitive (body id per pixel, -1 background; table and robot ids are not in gt_ids).
        gt_seg_after: same after the primitive.
        meta: free-form scalars (str/int/float) such as the stage and weight version.
    """

    frame_id: str
    actor_id: str
    episode: int
    step: int
    action: Action
    success: bool
    rgb_before: np.ndarray
    rgb_after: np.ndarray
    depth_before: np.ndarray
    depth_after: np.ndarray
    density: float
    mean_dist: float
    var_dist: float
    border_occupancy: float
    action_px: np.ndarray
    intrinsics: np.ndarray
    cam_pose: np.ndarray
    gt_ids: np.ndarray
    gt_poses_before: np.ndarray
    gt_poses_after: np.ndarray
    gt_seg_before: np.ndarray
    gt_seg_after: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
