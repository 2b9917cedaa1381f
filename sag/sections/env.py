"""Configuration of the SaG tabletop simulation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sag.sections import check_choices, choices

#: VPG's simulated workspace (metres, world frame): x, y, z limits.
WORKSPACE = ((-0.724, -0.276), (-0.224, 0.224), (-0.0001, 0.4))
Layout = Literal["random", "pile", "packed", "scattered", "auto"]
Segmenter = Literal["components", "ground-truth", "maskrcnn", "none"]
ObjectSet = Literal["toy-blocks", "novel", "vpg-blocks"]
PushReward = Literal["sag", "sag-density", "vpg"]
GripperKind = Literal["legacy", "rg2", "panda"]
PrimitiveChoice = Literal["stage", "policy"]
MostClutteredTie = Literal["index", "nearest"]
MaskInput = Literal["union", "separated"]
LAYOUTS, SEGMENTERS, OBJECT_SETS, PUSH_REWARDS, GRIPPERS = (
    choices(t) for t in (Layout, Segmenter, ObjectSet, PushReward, GripperKind)
)


@dataclass(frozen=True)
class EnvConfig:
    """Everything that shapes a :class:`actors.sim.env.SagEnv`.

    Attributes:
        object_set: ``"toy-blocks"`` (generated basic shapes, every side 2.5-5 cm),
            ``"vpg-blocks"`` (VPG's eight blocks at their sizes, up to 10 cm long) or
            ``"novel"`` (pybullet_data ``random_urdfs``); see :mod:`actors.sim.objects`.
        novel_split: which ids of the novel set to draw from: ``"train"`` (000-799),
            ``"test"`` (800-999; never used in training) or ``"pool"`` (000-039, a part of the
            train split: episodes and "seen objects" test scenes that share their objects).
        num_objects: objects per scene (VPG: 10 toy blocks; the paper's defaults are 10
            toy / 8 novel, cluttered 18 / 15; see :func:`default_num_objects`).
        layout: ``random`` (VPG's drop), ``pile`` (dense drop), ``packed`` (objects flat
            and close together), ``scattered`` (flat, well apart) or ``auto`` (packed for
            Stages I and III, scattered for Stage II).
        drop_margin: VPG's margin (m) between the workspace border and random drops.
        pile_radius: radius (m) of the disc the pile and packed layouts draw from.
        packed_gap: gap (m) between the bounding circles of packed objects.
        scattered_min_dist: minimum centre distance (m) of the scattered layout.
        camera_width, camera_height: image size in pixels (VPG: 640 x 480).
        fx, fy, cx, cy: pinhole intrinsics in pixels (VPG: 618.62, 618.62, 320, 240).
        camera_height_m: height (m) of the downward camera above the workspace centre.
        near, far: OpenGL clipping planes (m) of the simulated camera.
        heightmap_resolution: metres per heightmap pixel (0.002: 224 x 224).
        num_rotations: number of end-effector orientations k (16: 22.5 degrees).
        segmenter: ``components`` (connected components of the height map; touching
            objects merge), ``ground-truth`` (simulator buffer with corruption) or
            ``maskrcnn`` (a checkpoint, through ``sag.maskrcnn.load_segmenter``) or ``none``
            (no hypotheses: VPG's input, h_t = 0; random grasps go anywhere).
        segmenter_checkpoint: the Mask R-CNN checkpoint path for ``maskrcnn``.
        mask_h: what h_t holds of the hypotheses. ``union``: every hypothesis' pixels (the
            paper's "object binary masks", merged), which for objects standing above the
            table says little that d_t does not. ``separated``: the same with a gap of
            ``mask_gap_px`` pixels cut where two hypotheses meet, so that h_t also shows where
            one object ends and the next begins (``actors.sim.segmentation.separated``).
        mask_gap_px: half the width (pixels) of that gap on each side of a boundary.
        component_height: height (m) above the table that counts as an object pixel.
        min_mask_pixels: hypotheses smaller than this many heightmap pixels are dropped.
        merge_prob: ground-truth corruption: probability that a pair of touching
            objects is merged into one hypothesis.
        split_prob: probability that a ground-truth mask is split in two along its
            principal axis.
        drop_prob: probability that a ground-truth mask is dropped.
        cluster_threshold: p (m), the edge threshold of the clutter graph.
        most_cluttered_tie: which of the nodes with the most edges m_t marks (the paper is
            silent): ``index`` (the lowest; every committed checkpoint) or ``nearest`` (the one
            whose nearest neighbour is closest; :func:`sag.clutter.clutter_features`).
        singulation_done_p: the p (m) at which a Stage I episode is singulated and done:
            the largest p the evaluation scores (10 cm), so training and evaluation agree.
        cluster_ladder: Stage I only (not in the paper, off by default): the graph G, d(G),
            m_t and R_p are built at the smallest p of ``cluster_threshold``,
            ``cluster_threshold`` + 1 cm, ..., ``singulation_done_p`` at which the observed
            centres are not yet singulated, so that once the pile is apart at 6 cm the state and
            the reward ask for 7 cm, and so on (:func:`sag.clutter.ladder_threshold`). R_p
            compares both states at the p of the state before the push.
        max_pushes: pushes before Stage III must grasp (the paper: 8); also the push
            budget of a Stage I episode.
        max_steps_per_episode: step limit of an episode (not in the paper; chosen so that
            Stage III can clear 10 objects with a few pushes each).
        max_no_change: VPG's reset after this many steps that changed nothing.
        min_occupied_pixels: VPG's reset when fewer heightmap pixels are above 0.02 m.
        push_length: VPG's straight push stroke (m).
        push_edge_margin: ``actor.push_mask: inside`` keeps the pushes whose stroke ends at least
            this far (m) inside the workspace's edge. A block the finger drives ahead of it lies
            beyond the stroke's end by up to its own length, so the margin is the object set's
            longest side: 5 cm for the toy blocks (the default, every Stage I result), 10 cm for
            VPG's blocks (three of the eight are 10 cm long).
        push_tip_clearance: height (m) of the fingertips above the highest point of the
            push patch at the start of a push. VPG adds 0.026 m to the local maximum to put
            the *fingertip* of its RG2 there (its tool frame sits 0.026 m above the tip), so
            the tip lands on the local maximum; here the tool point (the middle of the finger
            pads) is ``FINGER_TIP_BELOW`` above the tip, and the tip keeps 3 mm off the
            surface so that a push over free table does not drag on it
            (:mod:`actors.sim.pushes`).
        push_patch: half-size (pixels) of the patch whose maximum height sets the push
            height (VPG: finger width / 2 = 5 px).
        push_collision_stop: the faithful gripper presets (``rg2``, ``panda``) only: a push's
            descent and stroke stop where the tool point lags its commanded path by more than
            ``actors.sim.primitives.MAX_LAG`` (1 cm; the constraint's lag in free motion is
            3.3 mm at 0.2 m/s): a robot arm's following-error stop, as when the palm or a finger
            lands on an object. A push whose descent stopped is not stroked: the gripper lifts
            from where it stopped (``blocked`` in ``info``). Off, the 100 N constraint keeps
            pressing whatever the gripper landed on and drags it along the stroke, which
            launched blocks at up to 15 m/s out of VPG's clutter
            (``results/stage3/first_push.py``); every row committed before this setting ran
            with it off. With it on, the push candidates (every push mask, the heuristic,
            exploration, the random floor) also leave out the starts whose palm would land
            (``actors.sim.pushes.palm_clear``). ``legacy`` ignores it.
        grasp_depth: VPG's descent below the height at the grasp pixel (m).
        grasp_min_height: lowest tool-point height above the table (m) for a grasp.
        lift_height: tool-point height (m) a grasp lifts to before success is read.
        gripper_speed: tool speed (m/s) along straight-line motions.
        finger_force: gripping force (N) of each finger of the ``legacy`` gripper (the
            ``rg2`` and ``panda`` presets use their datasheet's).
        gripper: ``legacy`` (the floating 8.5 cm gripper every committed result used),
            ``rg2`` (OnRobot RG2, the paper's and VPG's) or ``panda`` (the Franka hand of
            pybullet_data); stroke, fingers, force, friction, descent and success test in
            :mod:`actors.sim.gripper`.
        rest_velocity: a scene is at rest when every object is slower than this (m/s;
            Ravens: 5e-3).
        settle_steps: the most simulation steps spent waiting for rest.
        motion_steps: the most simulation steps of one straight-line motion.
        time_step: physics time step (s); 1/240 as in Ravens.
        moved_threshold: a displacement (m) that counts an object as moved in ``info``.
        push_reward: ``sag`` (the paper's R_p from the clutter features), ``sag-density`` (an
            experiment, not the paper: R_p whose 1.0 case is a d(G) decrease alone, |Sigma|
            rising pays 0.5 with a_d and a_var; results/stage1/reward-audit: the paper's |Sigma|
            case pays spreading that singulates nothing) or ``vpg`` (VPG's: 0.5 when the push
            changed the scene, else 0), for the VPG push-only baseline.
        primitive_choice: who picks the primitive in Stage III: ``stage`` (SaG's rule: push while
            d(G) > 0 and fewer than ``max_pushes`` pushes since the last grasp, then grasp) or
            ``policy`` (VPG: every step may be a push or a grasp, ``Observation.primitive`` is
            ``any`` and a network takes the primitive of the higher max Q).
    """

    object_set: ObjectSet = "toy-blocks"
    novel_split: Literal["train", "test", "pool"] = "train"
    num_objects: int = 10
    layout: Layout = "random"
    drop_margin: float = 0.1
    pile_radius: float = 0.07
    packed_gap: float = 0.004
    scattered_min_dist: float = 0.1
    camera_width: int = 640
    camera_height: int = 480
    fx: float = 618.62
    fy: float = 618.62
    cx: float = 320.0
    cy: float = 240.0
    camera_height_m: float = 0.7
    near: float = 0.01
    far: float = 2.0
    heightmap_resolution: float = 0.002
    num_rotations: int = 16
    segmenter: Segmenter = "components"
    segmenter_checkpoint: str = ""
    mask_h: MaskInput = "union"
    mask_gap_px: int = 2
    component_height: float = 0.01
    min_mask_pixels: int = 20
    merge_prob: float = 0.0
    split_prob: float = 0.0
    drop_prob: float = 0.0
    cluster_threshold: float = 0.06
    most_cluttered_tie: MostClutteredTie = "index"
    singulation_done_p: float = 0.10
    cluster_ladder: bool = False
    max_pushes: int = 8
    max_steps_per_episode: int = 50
    max_no_change: int = 10
    min_occupied_pixels: int = 300
    push_length: float = 0.10
    push_edge_margin: float = 0.05
    push_tip_clearance: float = 0.003
    push_patch: int = 5
    push_collision_stop: bool = True
    grasp_depth: float = 0.04
    grasp_min_height: float = 0.02
    lift_height: float = 0.15
    gripper_speed: float = 0.2
    finger_force: float = 30.0
    gripper: GripperKind = "legacy"
    rest_velocity: float = 5e-3
    settle_steps: int = 960
    motion_steps: int = 480
    time_step: float = 1.0 / 240.0
    moved_threshold: float = 0.005
    push_reward: PushReward = "sag"
    primitive_choice: PrimitiveChoice = "stage"

    def __post_init__(self) -> None:
        check_choices(self)
        if self.segmenter == "maskrcnn" and not self.segmenter_checkpoint:
            raise ValueError("segmenter 'maskrcnn' needs segmenter_checkpoint")
        if self.mask_gap_px < 1:
            raise ValueError(f"mask_gap_px must be >= 1, got {self.mask_gap_px}")
        if self.num_objects < 1:
            raise ValueError("num_objects must be >= 1")
        if self.num_rotations < 1:
            raise ValueError(f"num_rotations must be >= 1, got {self.num_rotations}")
        if not 0 < self.cluster_threshold <= self.singulation_done_p:
            raise ValueError(
                f"need 0 < cluster_threshold <= singulation_done_p, got {self.cluster_threshold} "
                f"and {self.singulation_done_p}"
            )
        half = (WORKSPACE[0][1] - WORKSPACE[0][0]) / 2
        if not 0 <= self.push_edge_margin < half:
            raise ValueError(f"push_edge_margin must be in [0, {half:.3f}) m, got {self.push_edge_margin}")
        if not self.heightmap_resolution > 0:
            raise ValueError(f"heightmap_resolution must be > 0, got {self.heightmap_resolution}")

    @property
    def heightmap_size(self) -> int:
        """Pixels per side of the square heightmap (224 at 2 mm)."""
        return int(round((WORKSPACE[0][1] - WORKSPACE[0][0]) / self.heightmap_resolution))


def default_num_objects(object_set: str, cluttered: bool) -> int:
    """The paper's scene sizes: toy blocks 10 (cluttered 18), novel 8 (cluttered 15)."""
    if object_set == "toy-blocks":
        return 18 if cluttered else 10
    return 15 if cluttered else 8
