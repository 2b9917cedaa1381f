"""What Stage III's first push does to VPG's dropped clutter (issue #22 point 4).

    python results/stage3/first_push.py [--trials-file actors/testcases/clear-10.jsonl]
        [--edge 0.10] [--ensemble CKPT ...] [--out results/stage3/first-push-clear-10.md]

Each committed clutter trial is loaded as `sag eval clear --mode sag` loads it (the same seeds,
env settings and policy as `sag-trunk-edge10/`: pushes from `stage1/sag.pt` within the `inside`
mask, the stroke's end `--edge` m inside the workspace's edge), and its first action is taken.
Per trial: every object's distance to the nearest workspace edge after the drop; the action;
the objects it moved; the objects it pushed out of the workspace, and how far inside the edge each
of them was before the push; whether the lost object is the one the finger's stroke meets first
(the pushed object) or a neighbour it drove. The table at the end counts the trials by what was
lost and by how far inside the edge the lost objects lay.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def edge_distance(xy: np.ndarray) -> np.ndarray:
    """Distance (m) of each (x, y) to the nearest edge of the workspace's square."""
    from sag.sections.env import WORKSPACE

    (x0, x1), (y0, y1), _ = WORKSPACE
    xy = np.asarray(xy).reshape(-1, 2)
    return np.min(np.stack([xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]]), axis=0)


def one_trial(index: int, line: str, seed: int, policy, cfg) -> dict:
    from actors.sim import scene
    from actors.sim.env import SagEnv
    from actors.sim.testcases import TestCase
    from sag.sections.env import WORKSPACE
    from sag.types import Stage

    tc = TestCase.from_json(line)
    env = SagEnv(cfg, seed=seed, actor_id=f"clear-{index}")
    rng = np.random.default_rng(seed)
    try:
        obs = env.reset(Stage.COORDINATION, tc)
        bodies = list(env.bodies)
        before = scene.poses(env.client, bodies)[:, :2]
        kinds = {b: s.kind for b, s in zip(bodies, env.object_specs())}
        acted = policy.act(obs, rng, env)
        a = acted.action
        peak = [0.0]  # the fastest any object moved during the action (m/s)
        step = env.physics.step

        def watched(n: int = 1) -> None:
            for _ in range(n):
                step(1)
                speeds = [np.linalg.norm(env.physics.c.getBaseVelocity(b)[0]) for b in bodies if b in env.bodies]
                peak[0] = max(peak[0], max(speeds, default=0.0))

        if a.primitive == "push":  # a grasp removes bodies mid-action
            env.physics.step = watched
        res = env.step(a)
        out = [int(b) for b in res.info.get("out_of_workspace_ids", [])]
        moved = [int(b) for b in res.info.get("moved_ids", [])]
        blocked = bool(res.info.get("blocked"))
    finally:
        env.close()
    (x0, _), (y0, _), _ = WORKSPACE
    start = np.array([x0 + (a.col + 0.5) * cfg.heightmap_resolution, y0 + (a.row + 0.5) * cfg.heightmap_resolution])
    t = 2 * np.pi * a.rotation / cfg.num_rotations
    direction = np.array([np.cos(t), np.sin(t)])
    # the object the stroke meets first: the nearest centre ahead of the start, within 3 cm of the line
    rel = before - start
    along, across = rel @ direction, np.abs(rel @ np.array([-direction[1], direction[0]]))
    ahead = np.where((along > 0) & (along < cfg.push_length + 0.05) & (across < 0.03))[0]
    first = bodies[int(ahead[np.argmin(along[ahead])])] if len(ahead) else None
    dist = edge_distance(before)
    by_id = dict(zip(bodies, dist))
    return {
        "index": index,
        "name": tc.name,
        "primitive": a.primitive,
        "objects": len(bodies),
        "edge_distance_min": float(dist.min()),
        "objects_within_5cm_of_edge": int((dist < 0.05).sum()),
        "push_start": start.round(4).tolist(),
        "push_direction_deg": round(float(np.degrees(t)), 1),
        "moved": len(moved),
        "blocked": blocked and a.primitive == "push",
        "peak_speed": round(peak[0], 3),
        "lost": out,
        "lost_edge_distance": [round(float(by_id[b]), 4) for b in out if b in by_id],
        "lost_is_first_met": [b == first for b in out],
        "lost_distance_to_start": [round(float(np.linalg.norm(before[bodies.index(b)] - start)), 4) for b in out],
        # the lost object's bearing from the push's start, against the push direction (0: straight ahead)
        "lost_bearing_deg": [
            round(float(np.degrees(_angle(before[bodies.index(b)] - start, direction))), 1) for b in out
        ],
        "lost_kind": [kinds[b] for b in out],
    }


def _angle(v: np.ndarray, u: np.ndarray) -> float:
    """The unsigned angle (rad) between ``v`` and the unit vector ``u``."""
    return float(np.arccos(np.clip(v @ u / max(np.linalg.norm(v), 1e-9), -1.0, 1.0)))


def main(argv=None) -> int:
    from lab.evaluation.clear import trial_seeds
    from lab.evaluation.common import env_config
    from lab.evaluation.policies import PolicySpec, build
    from actors.sim.testcases import load_testcases

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials-file", default="actors/testcases/clear-10.jsonl")
    ap.add_argument("--edge", type=float, default=0.10, help="env.push_edge_margin (m)")
    ap.add_argument("--checkpoint", default="results/stage1/sag.pt")
    ap.add_argument("--grasp-checkpoint", default="results/stage2/sag-stage2-trunk.pt")
    ap.add_argument("--ensemble", action="append", default=[])
    ap.add_argument("--set", action="append", default=[], metavar="env.FIELD=VALUE", help="more env settings")
    ap.add_argument("--out", default="", help="markdown table (default: stdout)")
    ap.add_argument("--json", default="", help="per-trial JSON lines")
    args = ap.parse_args(argv)

    cases = load_testcases(Path(args.trials_file))
    sets = [
        "env.layout=random",
        "env.object_set=vpg-blocks",
        "env.gripper=rg2",
        f"env.push_edge_margin={args.edge}",
        *args.set,
    ]
    cfg = env_config(None, sets, num_objects=max(len(c.objects) for c in cases), object_set=cases[0].object_set)
    spec = PolicySpec(
        name="sag",
        checkpoint=args.checkpoint,
        grasp_checkpoint=args.grasp_checkpoint,
        push_ensemble=tuple(args.ensemble),
        push_mask="inside",
    )
    policy = build(spec, cfg)
    seeds = trial_seeds(0, len(cases))  # as `sag eval clear` at its default seed
    rows = [one_trial(i, c.to_json(), s, policy, cfg) for i, (c, s) in enumerate(zip(cases, seeds))]
    if args.json:
        Path(args.json).write_text("".join(json.dumps(r) + "\n" for r in rows))
    lost = [r for r in rows if r["lost"]]
    pushes = [r for r in rows if r["primitive"] == "push"]
    lost_d = [d for r in lost for d in r["lost_edge_distance"]]
    first = sum(x for r in lost for x in r["lost_is_first_met"])
    n_lost = sum(len(r["lost"]) for r in lost)
    all_d = np.array([r["edge_distance_min"] for r in rows])
    lines = [
        f"# The first action of Stage III on `{args.trials_file}` (edge margin {args.edge} m)",
        "",
        f"`python results/stage3/first_push.py --trials-file {args.trials_file} --edge {args.edge}"
        + "".join(f" --ensemble {e}" for e in args.ensemble)
        + "".join(f" --set {e}" for e in args.set)
        + "`",
        "",
        f"- trials: {len(rows)}; first action a push in {sum(r['primitive'] == 'push' for r in rows)}",
        f"- first pushes stopped in their descent or stroke (`blocked`): {sum(r['blocked'] for r in rows)}",
        f"- trials whose first push lost an object: {len(lost)} ({n_lost} objects)",
        f"- the fastest object during the first push (m/s; the gripper moves at 0.2): median "
        f"{np.median([r['peak_speed'] for r in pushes]):.2f}, max {max(r['peak_speed'] for r in pushes):.2f}; "
        f"above 1 m/s in {sum(r['peak_speed'] > 1 for r in pushes)} pushes, "
        f"{sum(r['peak_speed'] > 1 and bool(r['lost']) for r in pushes)} of them lost an object",
        f"- of the lost objects, the one the stroke meets first: {first}; a neighbour it drove: {n_lost - first}",
        f"- lost objects' kinds: {dict(collections.Counter(k for r in lost for k in r['lost_kind']))}",
        "- lost objects' bearing from the push's start against its direction (deg): "
        + ", ".join(f"{b:.0f}" for b in sorted(b for r in lost for b in r["lost_bearing_deg"])),
        "- lost objects' distance inside the edge before the push (cm): "
        + ", ".join(f"{100 * d:.1f}" for d in sorted(lost_d)),
        f"- every trial's nearest object to the edge after the drop (cm): median {100 * np.median(all_d):.1f}, "
        f"{int((all_d < 0.05).sum())} of {len(rows)} trials have one within 5 cm",
        "",
        "| trial | objects within 5 cm of the edge | nearest (cm) | push start (m) | direction (deg) | blocked "
        "| peak speed (m/s) | moved | lost: kind, edge distance (cm), first met, from start (cm), bearing (deg) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lost_s = "; ".join(
            f"{k}, {100 * d:.1f}, {'yes' if f else 'no'}, {100 * s:.1f}, {b:.0f}"
            for k, d, f, s, b in zip(
                r["lost_kind"],
                r["lost_edge_distance"],
                r["lost_is_first_met"],
                r["lost_distance_to_start"],
                r["lost_bearing_deg"],
            )
        )
        lines.append(
            f"| {r['index']} | {r['objects_within_5cm_of_edge']} | {100 * r['edge_distance_min']:.1f} | "
            f"{r['push_start']} | {r['push_direction_deg']} | {'yes' if r['blocked'] else '-'} | "
            f"{r['peak_speed']:.2f} | {r['moved']} | "
            f"{lost_s or '-'} |"
        )
    text = "\n".join(lines) + "\n"
    if args.out:
        Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
