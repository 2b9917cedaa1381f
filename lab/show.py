"""``sag show``: draw what a policy saw and did, or what the labeler produced.

    sag show episode --policy heuristic --out shots/            # or --checkpoint ckpt.pt
    sag show labels --run runs/<id> --out shots/labels/

``episode``: one episode (default: Stage I on singulation trial 0), per step a PNG sheet
with the colour heightmap c_t, h_t, m_t, the push and grasp Q-maps (max over the k
rotations; a network policy only) with the chosen action (arrow: push along its
direction, bar: the grasp's closing axis), the reward and the reward case; plus an
animated GIF of the sheets.  ``labels``: for each labelled image of
``runs/<id>/labels/*/coco/`` (one annotations file or its shards) the frame with its masks and the manifest's
classifier probability and IoU against the simulator.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

GRIPPER_BAR_M = 0.06  #: drawn length of the grasp bar (m)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_action(ax, action, k: int, res: float, push_length: float, color: str = "red") -> None:
    """Arrow (push) or bar (grasp) at the action's pixel; angle r * 2 pi / k in (col, row)."""
    th = action.rotation * 2 * math.pi / k
    dx, dy = math.cos(th), math.sin(th)
    x, y = action.col, action.row
    if action.primitive == "push":
        n = push_length / res
        ax.annotate("", xy=(x + n * dx, y + n * dy), xytext=(x, y), arrowprops=dict(arrowstyle="->", color=color, lw=2))
        ax.plot([x], [y], "o", color=color, ms=4)
    else:
        h = GRIPPER_BAR_M / res / 2
        ax.plot([x - h * dx, x + h * dx], [y - h * dy, y + h * dy], "-", color=color, lw=3)
        ax.plot([x], [y], "o", color=color, ms=4)


def step_sheet(
    path: Path,
    obs,
    action,
    reward: float,
    info: dict,
    step: int,
    push_q,
    grasp_q,
    k: int,
    res: float,
    push_length: float,
    title: str,
    inputs: tuple[bool, bool] = (True, True),
) -> Path:
    """One PNG: c_t, h_t, m_t, push Q, grasp Q, action and reward. ``inputs``: whether the
    network reads h_t and m_t (the paper's ablations leave one out)."""
    plt = _plt()
    s = obs.state
    fig, axes = plt.subplots(1, 5, figsize=(15, 3.6), dpi=90)
    unused = " - not an input here"
    panels = [
        ("c_t (colour heightmap)", s.color, None),
        ("h_t (hypotheses)" + ("" if inputs[0] else unused), s.mask, "gray"),
        ("m_t (most cluttered)" + ("" if inputs[1] else unused), s.cluttered, "gray"),
    ]
    for ax, (name, img, cmap) in zip(axes, panels):
        ax.imshow(img, cmap=cmap, vmin=0 if cmap else None, vmax=1 if cmap else None)
        ax.set_title(name, fontsize=9)
    for ax, name, q, prim in (
        (axes[3], "push Q (max over rotations)", push_q, "push"),
        (axes[4], "grasp Q (max over rotations)", grasp_q, "grasp"),
    ):
        if q is None:
            ax.imshow(s.color, alpha=0.25)
            ax.text(
                0.5, 0.5, "no Q-map\n(scripted policy)", ha="center", va="center", transform=ax.transAxes, fontsize=9
            )
        else:
            im = ax.imshow(np.max(q, axis=0), cmap="jet")
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        ax.set_title(name, fontsize=9)
        if action.primitive == prim:
            draw_action(ax, action, k, res, push_length, "white" if q is not None else "red")
    draw_action(axes[0], action, k, res, push_length)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        f"{title} | step {step}: {action.primitive} at (row {action.row}, col "
        f"{action.col}, rot {action.rotation}) | reward {reward:+.2f} "
        f"({info.get('reward_case', '')}) | d(G) {obs.features.density:.2f}"
        + (f" | done: {info['done_reason']}" if info.get("done_reason") else ""),
        fontsize=10,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_gif(pngs: list[Path], path: Path, ms: int = 900) -> Path:
    from PIL import Image

    frames = [Image.open(p).convert("RGB") for p in pngs]
    size = frames[0].size
    frames = [f if f.size == size else f.resize(size) for f in frames]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=ms, loop=0)
    return path


def show_episode(args) -> int:
    from actors.sim.env import SagEnv
    from actors.sim.testcases import load_testcases
    from lab.evaluation.common import env_config
    from lab.evaluation.policies import PolicySpec, build
    from lab.evaluation.singulation import DEFAULT_TRIALS
    from sag.types import Stage

    name = "sag" if args.checkpoint else args.policy
    policy = build(PolicySpec(name, args.checkpoint or "", args.q_filter))
    cfg = env_config(args.config, args.sets)
    stage = Stage(args.stage)
    tc = None
    if stage != Stage.GRASPING and args.trial >= 0:
        tc = load_testcases(DEFAULT_TRIALS)[args.trial]
    else:
        from dataclasses import replace

        cfg = replace(cfg, layout="auto")
    env = SagEnv(cfg, seed=args.seed, actor_id="show")
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pngs: list[Path] = []
    title = f"{policy.spec.label} | stage {stage.name}" + (f" | {tc.name}" if tc else "")
    try:
        obs = env.reset(stage, tc)
        for step in range(args.max_steps):
            acted = policy.act(obs, rng, env)
            res = env.step(acted.action)
            pngs.append(
                step_sheet(
                    out / f"step-{step:03d}.png",
                    obs,
                    acted.action,
                    res.reward,
                    res.info,
                    step,
                    acted.push_q,
                    acted.grasp_q,
                    cfg.num_rotations,
                    cfg.heightmap_resolution,
                    cfg.push_length,
                    title,
                    (policy.info.get("use_mask_h", True), policy.info.get("use_mask_m", True)),
                )
            )
            print(pngs[-1])
            obs = res.observation
            if res.done:
                break
    finally:
        env.close()
    if pngs:
        print(write_gif(pngs, out / "episode.gif"))
    return 0


# ------------------------------------------------------------------ labels
def label_items(run: Path) -> list[dict]:
    """Every labelled image of a run: image path, masks (RLE), manifest row."""
    items = []
    from sag.coco import has_dataset, load_dataset

    for coco in sorted(d for d in run.glob("labels/*/coco") if has_dataset(str(d))):
        data = load_dataset(str(coco))
        manifest = {}
        mf = coco.parent / "manifest.jsonl"
        if mf.is_file():
            for line in mf.read_text().splitlines():
                if line.strip():
                    row = json.loads(line)
                    manifest[row.get("frame_id")] = row
        by_image: dict[int, list] = {}
        for a in data.get("annotations", []):
            by_image.setdefault(a["image_id"], []).append(a)
        for img in data.get("images", []):
            fid = img.get("sag", {}).get("frame_id") or Path(img["file_name"]).stem
            items.append(
                {
                    "image": coco / img["file_name"],
                    "frame_id": fid,
                    "anns": by_image.get(img["id"], []),
                    "meta": img.get("sag", {}),
                    "manifest": manifest.get(fid, {}),
                }
            )
    return items


def label_sheet(item: dict, path: Path) -> Path:
    import cv2
    from pycocotools import mask as mask_util

    from sag.coco import encode_rle_bytes

    plt = _plt()
    bgr = cv2.imread(str(item["image"]), cv2.IMREAD_COLOR)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr is not None else np.zeros((480, 640, 3), np.uint8)
    overlay = rgb.astype(np.float32) / 255.0
    colours = plt.get_cmap("tab10")
    for i, a in enumerate(item["anns"]):
        m = mask_util.decode(encode_rle_bytes(a["segmentation"])).astype(bool)
        c = np.array(colours(i % 10)[:3])
        overlay[m] = 0.45 * overlay[m] + 0.55 * c
    man = item["manifest"]
    prob = man.get("probability", item["meta"].get("probability"))
    iou = man.get("iou")
    sources = [a.get("sag_source", "") for a in item["anns"]]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), dpi=90)
    axes[0].imshow(rgb)
    axes[0].set_title("frame I_t", fontsize=9)
    axes[1].imshow(overlay)
    axes[1].set_title(f"{len(item['anns'])} mask(s): {', '.join(sources)}", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    ptxt = "classifier off" if prob is None else f"P(single object moved) = {prob:.3f}"
    itxt = "n/a" if not iou else ", ".join(f"{v:.2f}" for v in iou)
    fig.suptitle(
        f"{item['frame_id']} | {man.get('primitive', item['meta'].get('primitive', ''))} | "
        f"{ptxt} | IoU vs simulator: {itxt}",
        fontsize=10,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def show_labels(args) -> int:
    run = Path(args.run)
    items = label_items(run)
    if not items:
        print(f"sag show labels: no labelled images under {run}/labels/*/coco/", file=sys.stderr)
        return 1
    for item in items[: args.limit]:
        print(label_sheet(item, Path(args.out) / f"{item['frame_id']}.png"))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="sag show", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="what", required=True)
    e = sub.add_parser("episode", help="PNG sheets and a GIF of one episode")
    e.add_argument("--checkpoint", help="learner checkpoint (greedy network policy)")
    e.add_argument("--policy", choices=("heuristic", "random", "oracle"), default="heuristic")
    e.add_argument("--q-filter", choices=("none", "mask_all", "mask_one"), default="none")
    e.add_argument("--stage", type=int, choices=(1, 2, 3), default=1)
    e.add_argument("--trial", type=int, default=0, help="singulation test case (stages 1, 3); -1 = a random scene")
    e.add_argument("--max-steps", type=int, default=8)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--config", help="YAML with the env section (default deploy/configs/cpu.yaml)")
    e.add_argument("--set", dest="sets", action="append", default=[])
    e.add_argument("--out", required=True)
    lb = sub.add_parser("labels", help="labelled frames with their masks, probability and IoU")
    lb.add_argument("--run", required=True, help="runs/<id>")
    lb.add_argument("--out", required=True)
    lb.add_argument("--limit", type=int, default=50)
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    return show_episode(args) if args.what == "episode" else show_labels(args)


if __name__ == "__main__":
    sys.exit(main())
