"""The gripper presets (legacy, rg2, panda) and VPG's block set in real PyBullet: a faithful
grasp fails for the right reasons (a block longer than the jaw, a finger on a neighbour,
nothing between the pads) and reports double grasps."""

import numpy as np
import pytest

from actors.sim.env import SagEnv
from actors.sim.gripper import CLOSED_Q, FINGER_HALF, OPEN_HALF, SPECS
from actors.sim.objects import VPG_BLOCKS, ObjectSpec, sample_spec
from actors.sim.testcases import TestCase
from sag.sections.env import WORKSPACE, EnvConfig
from sag.types import Action, Stage

RES = 0.002


def pixel(x, y):
    (x0, _), (y0, _), _ = WORKSPACE
    return int(round((y - y0) / RES - 0.5)), int(round((x - x0) / RES - 0.5))


def scene(*objs):
    """``(kind, size, x, y)`` tuples, upright, yaw 0."""
    return TestCase(
        "hand",
        objects=[ObjectSpec(k, s, (0.2, 0.6, 0.3), (x, y, s[2] / 2 + 1e-4), (0, 0, 0, 1)) for k, s, x, y in objs],
    )


def grasp_once(gripper, case, x, y, rotation=0):
    env = SagEnv(EnvConfig(segmenter="ground-truth", gripper=gripper), seed=0)
    try:
        obs = env.reset(Stage.GRASPING, case)
        before = {int(b): p.copy() for b, p in zip(obs.object_ids, obs.object_poses)}
        res = env.step(Action("grasp", *pixel(x, y), rotation))
        after = {int(b): p for b, p in zip(res.observation.object_ids, res.observation.object_poses)}
        return res, before, after
    finally:
        env.close()


CUBE5 = ("cube", (0.05,) * 3)
LONG = ("cuboid", (0.10, 0.05, 0.025))  # VPG's flat cuboid, 10 cm along x


def test_legacy_preset_is_the_old_gripper():
    s = SPECS["legacy"]
    assert s.open_width / 2 + s.finger_half[0] == pytest.approx(OPEN_HALF)
    assert s.closed_q == pytest.approx(CLOSED_Q) and s.finger_half == FINGER_HALF
    assert s.force is None and s.stop_force is None and not s.faithful_success
    assert EnvConfig().gripper == "legacy" and EnvConfig().object_set == "toy-blocks"
    with pytest.raises(ValueError, match="gripper"):
        EnvConfig(gripper="robotiq")


@pytest.mark.parametrize("gripper,width,force", [("rg2", 0.110, 40.0), ("panda", 0.080, 20.0)])
def test_faithful_presets_follow_their_datasheets(gripper, width, force):
    s = SPECS[gripper]
    assert s.open_width == width and s.force == force and s.finger_friction == 1.0
    assert s.stop_force is not None and s.descent_force <= 100.0 and s.faithful_success
    assert 2 * s.finger_half[1] == pytest.approx(0.02 if gripper == "rg2" else 0.021)
    assert 2 * s.finger_half[2] >= 0.05  # the palm clears a 5 cm block at the lowest grasp


@pytest.mark.parametrize("gripper", ["rg2", "panda"])
def test_faithful_grasp_lifts_a_5cm_cube(gripper):
    res, before, _ = grasp_once(gripper, scene((*CUBE5, -0.5, 0.05)), -0.5, 0.05)
    assert res.success and res.info["grasped_ids"] == list(before)
    assert not res.info["double_grasp"] and not res.info["blocked"]


def test_panda_jaw_is_too_narrow_across_a_10cm_block_but_not_along_it():
    across, _, after = grasp_once("panda", scene((*LONG, -0.5, 0.05)), -0.5, 0.05, rotation=0)
    assert not across.success and across.info["blocked"]  # a finger lands on the block
    assert len(after) == 1
    along, _, _ = grasp_once("panda", scene((*LONG, -0.5, 0.05)), -0.5, 0.05, rotation=4)  # 90 degrees
    assert along.success


def test_rg2_opens_wider_than_the_10cm_block():
    res, _, _ = grasp_once("rg2", scene((*LONG, -0.5, 0.05)), -0.5, 0.05, rotation=0)
    assert res.success


@pytest.mark.parametrize("gripper", ["rg2", "panda"])
def test_finger_on_a_neighbour_stops_the_descent_and_fails(gripper):
    case = scene(("cube", (0.03,) * 3, -0.5, 0.05), (*CUBE5, -0.5 + 0.06, 0.05))
    res, before, after = grasp_once(gripper, case, -0.5, 0.05)
    assert not res.success and res.info["blocked"]
    moved = [np.linalg.norm(after[b][:3] - before[b][:3]) for b in before]
    assert max(moved) < 0.01  # it did not bulldoze the neighbour away


@pytest.mark.parametrize("gripper", ["rg2", "panda"])
def test_two_blocks_between_the_pads_are_a_double_grasp(gripper):
    cube = ("cube", (0.03,) * 3)
    res, before, after = grasp_once(gripper, scene((*cube, -0.517, 0.05), (*cube, -0.483, 0.05)), -0.5, 0.05)
    assert res.success and res.info["double_grasp"]
    assert sorted(res.info["grasped_ids"]) == sorted(before) and not after


def test_faithful_empty_grasp_fails():
    res, _, after = grasp_once("rg2", scene((*CUBE5, -0.5, 0.05)), -0.4, -0.1)
    assert not res.success and not res.info["grasped_ids"] and len(after) == 1


def test_vpg_blocks_are_vpgs_eight_fixed_sizes():
    rng = np.random.default_rng(0)
    specs = [sample_spec("vpg-blocks", "train", rng) for _ in range(200)]
    sizes = {(s.kind, s.size) for s in specs}
    assert sizes == set(VPG_BLOCKS)
    assert sum(max(s.size) > 0.085 for s in specs) > 40  # some are longer than any jaw is wide
    assert all(max(s.size) <= 0.1 for s in specs)


def test_grasp_evaluation_in_clutter_with_rg2_and_vpg_blocks():
    from lab.evaluation.grasp import evaluate
    from lab.evaluation.policies import PolicySpec

    out = evaluate(
        PolicySpec("random"),
        6,
        3,
        sets=["env.gripper=rg2", "env.object_set=vpg-blocks"],
        layout="random",
    )
    assert out["layout"] == "random" and out["env"]["layout"] == "random"
    assert out["gripper"] == "rg2" and out["object_set"] == "vpg-blocks"
    assert out["summary"]["n"] == 3 and 0 <= out["doubles"] <= out["summary"]["k"]
    with pytest.raises(ValueError, match="layout"):
        evaluate(PolicySpec("random"), 6, 1, layout="heap")


def test_no_segmenter_gives_vpg_its_blind_state_and_random_grasps_anywhere():
    from actors.sim.policies import RandomPolicy

    cfg = EnvConfig(segmenter="none", gripper="rg2", object_set="vpg-blocks", layout="random", num_objects=6)
    env = SagEnv(cfg, seed=3)
    try:
        obs = env.reset(Stage.GRASPING)
        assert not obs.state.mask.any() and len(obs.state.centers) == 0
        assert (obs.state.depth > 0.02).sum() > 300  # the objects are there, only unsegmented
        rng = np.random.default_rng(0)
        picks = [RandomPolicy(cfg).act(obs, Stage.GRASPING, rng) for _ in range(200)]
        on = sum(obs.state.depth[a.row, a.col] > cfg.component_height for a in picks)
        assert 0 < on < 150  # uniform over the heightmap, not over objects
        res = env.step(picks[0])
        assert not res.observation.state.mask.any()
    finally:
        env.close()


def push_once(case, x, y, rotation=0, **env):
    """One push from (x, y) with the rg2; (result, displacement of each object in m)."""
    env = SagEnv(EnvConfig(segmenter="ground-truth", gripper="rg2", **env), seed=0)
    try:
        obs = env.reset(Stage.SINGULATION, case)
        before = {int(b): p.copy() for b, p in zip(obs.object_ids, obs.object_poses)}
        res = env.step(Action("push", *pixel(x, y), rotation))
        after = {int(b): p for b, p in zip(res.observation.object_ids, res.observation.object_poses)}
        return res, {b: float(np.linalg.norm(after[b][:3] - before[b][:3])) for b in before if b in after}
    finally:
        env.close()


def stack(x, y):
    """Two 5 cm cubes, one on the other: 10 cm tall, above the palm of a push at table height."""
    return TestCase(
        "stack",
        objects=[
            ObjectSpec("cube", (0.05,) * 3, (0.2, 0.6, 0.3), (x, y, 0.025 + 1e-4), (0, 0, 0, 1)),
            ObjectSpec("cube", (0.05,) * 3, (0.6, 0.2, 0.3), (x, y, 0.075 + 2e-4), (0, 0, 0, 1)),
        ],
    )


def test_rg2_push_whose_palm_lands_on_a_stack_stops_instead_of_dragging_it():
    # the fingertip's start patch is free table (the stack's face is 1.5 cm ahead), but the palm,
    # 5 cm above the tip and 6.5 cm ahead of it, lands on the 10 cm stack
    res, moved = push_once(stack(-0.50, 0.05), -0.56, 0.05)
    assert res.info["blocked"] and max(moved.values()) < 0.005 and not res.info["out_of_workspace_ids"]
    # without the following-error stop the 100 N constraint drags the stack along the stroke
    res, moved = push_once(stack(-0.50, 0.05), -0.56, 0.05, push_collision_stop=False)
    assert res.info["blocked"] and min(moved.values()) > 0.03


def test_rg2_push_over_free_table_is_unchanged_by_the_collision_stop():
    for stop in (True, False):
        res, moved = push_once(scene((*CUBE5, -0.50, 0.05)), -0.56, 0.05, push_collision_stop=stop)
        assert not res.info["blocked"] and 0.06 < max(moved.values()) < 0.09


@pytest.mark.parametrize(
    "dx,dy,rotation,clear",
    [
        (0.06, 0.0, 0, False),  # the stack 6 cm ahead: under the palm, 6.5 cm long each way
        (0.09, 0.0, 0, True),  # 9 cm ahead: the palm comes down in front of it, the stroke drives it
        (-0.07, 0.0, 0, False),  # behind the start: under the palm too
        (0.0, 0.06, 0, True),  # 6 cm beside a push along x: beyond the palm's 2 cm half-width
        (0.0, 0.06, 4, False),  # the same start, pushing along y: now under the palm
    ],
)
def test_palm_clear_predicts_which_rg2_pushes_land_on_a_stack(dx, dy, rotation, clear):
    from actors.sim.pushes import palm_clear

    cfg = EnvConfig(segmenter="ground-truth", gripper="rg2")
    x, y = -0.50, 0.05
    env = SagEnv(cfg, seed=0)
    try:
        depth = env.reset(Stage.SINGULATION, stack(x, y)).state.depth
    finally:
        env.close()
    row, col = pixel(x - dx, y - dy)
    assert bool(palm_clear(depth, rotation, cfg)[row, col]) == clear
    res, _ = push_once(stack(x, y), x - dx, y - dy, rotation)
    assert res.info["blocked"] == (not clear)
    # the legacy gripper and the stop turned off predict no landing: their pushes are not stopped
    for off in (EnvConfig(gripper="legacy"), EnvConfig(gripper="rg2", push_collision_stop=False)):
        assert palm_clear(depth, rotation, off).all()


def test_rg2_free_motion_lags_well_inside_the_collision_stop():
    """The following-error stop (1 cm) sits well above the constraint's lag in free motion."""
    from actors.sim import primitives

    env = SagEnv(EnvConfig(segmenter="ground-truth", gripper="rg2"), seed=0)
    try:
        env.reset(Stage.SINGULATION, scene((*CUBE5, -0.40, 0.15)))
        grip, phys, lags = env.gripper, env.physics, []
        step = phys.step

        def watched(n=1):
            for _ in range(n):
                step(1)
                lags.append(float(np.linalg.norm(grip.target - grip.tool_position())))

        phys.step = watched
        grip.teleport(np.array([-0.60, -0.10, 0.15]), 0.0, opening=0.0)
        assert primitives.move_line(grip, phys, np.array([-0.60, -0.10, 0.02]), env.cfg, max_lag=primitives.MAX_LAG)
        assert primitives.move_line(grip, phys, np.array([-0.50, -0.10, 0.02]), env.cfg, max_lag=primitives.MAX_LAG)
        print(f"max lag in free motion: {1000 * max(lags):.1f} mm")
        assert 0 < max(lags) < primitives.MAX_LAG / 2
    finally:
        env.close()
