"""Writing results: JSON, Markdown tables and PNG plots (matplotlib, Agg)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np


def _pct(r: dict) -> str:
    lo, hi = r["ci95"]
    return f"{100 * r['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def write_json(result: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1, default=_default) + "\n")
    return path


def _default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def load_json(path: str | Path) -> dict[str, Any]:
    return json.loads(Path(path).read_text())


# ------------------------------------------------------------------ tables
def singulation_table(results: list[dict[str, Any]]) -> str:
    """Success after the last push per threshold p, 95 % Wilson interval and n."""
    ps = list(results[0]["summary"]["thresholds"])
    last = results[0]["max_pushes"]
    head = (
        "| policy | n | "
        + " | ".join(f"p = {p} cm" for p in ps)
        + " | mean over p | trials lost (object left) | pushes that changed the scene |"
    )
    lines = [
        f"Singulation success within {last} pushes, all objects on the table (95 % Wilson " "interval)",
        "",
        head,
        "|" + " --- |" * (len(ps) + 5),
    ]
    for r in results:
        s = r["summary"]
        cells = [_pct(s["thresholds"][p]["final"]) for p in ps]
        lost = s.get("object_lost")
        ch = s.get("pushes_changed")
        lines.append(
            f"| {r['policy']} | {s['n']} | "
            + " | ".join(cells)
            + f" | {100 * s['mean_over_p'][-1]:.1f} % | "
            + ("?" if lost is None else f"{lost} of {s['n']}")
            + " | "
            + (f"{ch['k']} of {ch['n']} ({_pct(ch)})" if ch else "?")
            + " |"
        )
    return "\n".join(lines) + "\n"


def grasp_table(results: list[dict[str, Any]]) -> str:
    lines = [
        "Grasp success over the last attempts (95 % Wilson interval)",
        "",
        "| policy | checkpoint | Q filter | segmenter | objects | n | success |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        s, spec = r["summary"], r.get("policy_spec") or {}
        ckpt = Path(spec["checkpoint"]).name if spec.get("checkpoint") else "-"
        seg = r["segmenter_label"]
        if seg == "maskrcnn":  # which Mask R-CNN: its file
            seg = f"maskrcnn {Path(r['segmenter']).parent.name}/{Path(r['segmenter']).name}"
        lines.append(
            f"| {r['policy']} | {ckpt} | {spec.get('q_filter', 'none')} | {seg} | {r['objects']} | "
            f"{s['n']} | {_pct(s)} |"
        )
    return "\n".join(lines) + "\n"


def clear_table(results: list[dict[str, Any]]) -> str:
    """VPG's metrics of ``sag eval clear`` results, one row each."""
    lines = [
        "Clearing the table (VPG's metrics; 95 % Wilson intervals)",
        "",
        "| policy | checkpoint | mode | trials | n | completion | grasp success | action efficiency | lost |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        s, spec = r["summary"], r.get("policy_spec") or {}
        ckpt = Path(spec["checkpoint"]).name if spec.get("checkpoint") else "-"
        eff = "-" if s["action_efficiency"] is None else f"{100 * s['action_efficiency']:.1f} %"
        lines.append(
            f"| {r['policy']} | {ckpt} | {r['mode']} | {Path(r['trials_file']).name} | {s['n']} | "
            f"{_pct(s['completion'])} | {_pct(s['grasp_success'])} ({s['grasp_success']['n']} grasps) | {eff} | "
            f"{s['objects_lost']} |"
        )
    return "\n".join(lines) + "\n"


def segmentation_table(result: dict[str, Any]) -> str:
    lines = [
        "Segmentation on the simulated test scenes (AP: COCO mask AP; P/R/F: overlap and "
        "boundary, Hungarian matching)",
        "",
        "| method | scenes | images | AP50 | AP75 | AP50:95 | overlap P | overlap R | overlap F "
        "| boundary P | boundary R | boundary F |",
        "|" + " --- |" * 12,
    ]
    for m in result["methods"]:
        for scene, r in m["per_set"].items():
            ap = r["ap"]
            ap_cells = (
                [f"{100 * ap['AP50']:.1f}", f"{100 * ap['AP75']:.1f}", f"{100 * ap['AP']:.1f}"]
                if m["ap_meaningful"]
                else ["n/a"] * 3
            )
            o, b = r["overlap"], r["boundary"]
            lines.append(
                f"| {m['name']} | {scene} | {r['images']} | "
                + " | ".join(ap_cells)
                + " | "
                + " | ".join(
                    f"{100 * v:.1f}" for v in (o["precision"], o["recall"], o["f"], b["precision"], b["recall"], b["f"])
                )
                + " |"
            )
    lines.append("")
    lines.append("Connected components have no scores (1.0 each): their AP is not meaningful (n/a).")
    from labeler.segmetrics import ERROR_KINDS as kinds

    rows = [(m["name"], s, r) for m in result["methods"] for s, r in m["per_set"].items() if "objects_by_kind" in r]
    if rows:
        lines += [
            "",
            "What became of each object (the masks of the P/R/F columns; labeler.segmetrics.object_errors): "
            "good IoU >= 0.75, loose 0.5-0.75, merged into a larger mask, split into smaller ones, missed",
            "",
            "| method | scenes | objects | " + " | ".join(kinds) + " |",
            "|" + " --- |" * (3 + len(kinds)),
        ]
        for name, s, r in rows:
            e, n = r["objects_by_kind"], max(1, r["objects"])
            cells = " | ".join(f"{e[k]} ({100 * e[k] / n:.0f} %)" for k in kinds)
            lines.append(f"| {name} | {s} | {r['objects']} | {cells} |")
    return "\n".join(lines) + "\n"


def table_for(result: dict[str, Any]) -> str:
    kind = result.get("kind")
    if kind == "singulation":
        return singulation_table([result])
    if kind == "grasp":
        return grasp_table([result])
    if kind == "segmentation":
        return segmentation_table(result)
    if kind == "clear":
        return clear_table([result])
    if kind == "qrank":
        from lab.evaluation.qrank import table

        return table(result)
    raise ValueError(f"unknown result kind {kind!r}")


# ------------------------------------------------------------------ plots
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_thresholds(result: dict[str, Any], path: str | Path) -> Path:
    """Fig. diff_thresh: success rate vs number of pushes, one line per p."""
    plt = _plt()
    s = result["summary"]
    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=120)
    for p, d in s["thresholds"].items():
        ys = [100 * c["rate"] for c in d["curve"]]
        lo = [100 * c["ci95"][0] for c in d["curve"]]
        hi = [100 * c["ci95"][1] for c in d["curve"]]
        (line,) = ax.plot(s["pushes"], ys, marker="o", ms=3, label=f"p = {p} cm")
        ax.fill_between(s["pushes"], lo, hi, color=line.get_color(), alpha=0.08)
    ax.set_xlabel("number of pushes")
    ax.set_ylabel("singulation success (%)")
    ax.set_ylim(0, 100)
    ax.set_xticks(s["pushes"])
    ax.grid(alpha=0.3)
    ax.set_title(f"{result['policy']}: success vs pushes (n = {s['n']})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_policies(results: list[dict[str, Any]], path: str | Path) -> Path:
    """Fig. bs: success averaged over p vs number of pushes, one line per policy."""
    plt = _plt()
    many = len(results) > 8  # the legend goes beside the axes, so it never covers the lines
    fig, ax = plt.subplots(figsize=(8.5 if many else 5, max(3.6, 0.19 * len(results) + 0.8)), dpi=120)
    colours = plt.get_cmap("tab10").colors
    for i, r in enumerate(results):
        s = r["summary"]
        # ten colours, then the same colours dashed (then dotted): no two lines look alike
        ax.plot(
            s["pushes"],
            [100 * v for v in s["mean_over_p"]],
            marker="o",
            ms=3,
            color=colours[i % 10],
            linestyle=("-", "--", ":", "-.")[i // 10 % 4],
            label=f"{r['policy']} (n = {s['n']})",
        )
    ax.set_xlabel("number of pushes")
    ax.set_ylabel("success averaged over p = 6..10 cm (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    if many:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    else:
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_all(
    result: dict[str, Any], json_path: str | Path | None, out_dir: str | Path | None, stem: str
) -> dict[str, str]:
    """Write the JSON, the Markdown table and (singulation) the plot; return the paths."""
    written: dict[str, str] = {}
    out = Path(out_dir) if out_dir else None
    if json_path is None and out is not None:
        json_path = out / f"{stem}.json"
    if json_path is not None:
        written["json"] = str(write_json(result, json_path))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        md = out / f"{stem}.md"
        md.write_text(table_for(result))
        written["table"] = str(md)
        if result["kind"] == "singulation":
            written["plot"] = str(plot_thresholds(result, out / f"{stem}-thresholds.png"))
            written["plot_mean"] = str(plot_policies([result], out / f"{stem}-mean.png"))
    return written
