"""``sag report runs/<id>``: one Markdown + HTML report of a run's evaluation results.

Collects every ``runs/<id>/eval/**/*.json`` written by ``sag eval`` (singulation, grasp,
segmentation), writes their tables and plots beside the paper's published numbers
(:data:`PAPER`, copied from the ECCV 2022 paper's tables/figure text, cited per entry)
and the run's ``summary.txt`` to ``runs/<id>/report/report.md`` and ``report.html``.

The paper's numbers come from V-REP scenes (UR5 + RG2, DenseNet-121, Detectron2
Mask R-CNN); this project's simulation is a PyBullet re-implementation with different
objects, physics, training budget and networks, so the two columns are a reference,
not a like-for-like comparison.
"""

from __future__ import annotations

import argparse
import html
import shutil
import sys
from pathlib import Path
from typing import Any, Sequence

#: The paper's headline numbers (Self-Supervised Interactive Object Segmentation Through
#: a Singulation-and-Grasping Approach, ECCV 2022; /work/shared/paper/sag-eccv2022.tex).
#: the column order of the paper's segmentation tables
AP_COLUMNS = [
    "Default AP50",
    "Default AP75",
    "Default AP50:95",
    "Cluttered AP50",
    "Cluttered AP75",
    "Cluttered AP50:95",
]

PAPER: dict[str, dict[str, Any]] = {
    "singulation": {
        "source": "Sec. 5.2 text on Fig. diff_thresh and Fig. bs (the figures' data are not in the .tex)",
        "SaG success after 8 pushes, p = 6 cm": "about 80 %",
        "SaG success after 8 pushes, p = 10 cm": "over 50 %",
        "SaG vs VPG push-only, mean over p, after 8 pushes": "about 60 points better",
    },
    "segmentation_toy": {
        "source": "Table tab:ablation (toy blocks, simulation; COCO mask AP, %)",
        "columns": AP_COLUMNS,
        "rows": {
            "SaG (OPF)": [98.7, 96.6, 87.8, 88.6, 81.0, 73.0],
            "SaG (no OPF)": [96.8, 94.7, 81.5, 87.8, 80.6, 72.1],
            "SaG no m_t (OPF)": [98.3, 95.9, 81.6, 86.1, 78.2, 69.1],
            "SaG no h_t (OPF)": [93.2, 90.5, 79.0, 82.6, 73.1, 65.4],
            "SaG grasp (OPF)": [97.1, 94.5, 83.4, 86.8, 79.7, 71.7],
            "SaG push (OPF)": [96.7, 94.1, 80.1, 85.7, 77.0, 69.7],
            "SaG push (no OPF)": [94.2, 92.0, 77.7, 85.5, 76.9, 68.2],
            "SaG-maskone (OPF)": [98.0, 95.7, 86.0, 87.3, 77.9, 70.5],
            "SaG-maskall (OPF)": [97.9, 95.7, 86.0, 85.6, 77.1, 69.5],
            "VPG (OPF)": [89.2, 86.3, 69.4, 81.4, 72.1, 65.0],
            "SelfDeepMask (OPF)": [77.4, 66.4, 53.7, 52.0, 32.0, 29.9],
            "SelfDeepMask (no OPF)": [74.6, 62.1, 50.4, 43.9, 26.9, 24.6],
            "DeepMask (OPF)": [71.9, 48.0, 41.1, 50.4, 31.4, 29.3],
            "SBI": [72.1, 54.2, 45.6, 52.8, 29.1, 27.3],
        },
    },
    "segmentation_ycb": {
        "source": "Table tab:ycb (YCB objects, simulation; COCO mask AP, %)",
        "columns": AP_COLUMNS,
        "rows": {
            "SaG (OPF)": [92.9, 82.8, 73.9, 84.7, 66.8, 61.7],
            "SaG (no OPF)": [91.7, 82.7, 73.1, 81.5, 65.1, 58.7],
            "SelfDeepMask (OPF)": [72.0, 37.8, 38.7, 52.6, 22.8, 25.6],
            "SelfDeepMask (no OPF)": [70.4, 39.1, 38.6, 51.6, 23.3, 25.6],
            "DeepMask (OPF)": [69.8, 28.2, 33.6, 51.3, 18.9, 23.6],
            "SBI": [68.3, 26.5, 32.2, 47.7, 14.9, 20.8],
        },
    },
    "grasp": {
        "source": "Table ablation2 (top-down grasp success over the last 1000 attempts, %)",
        "columns": ["SaG-VPG", "UOIS-VPG", "VPG"],
        "rows": {"6 toy blocks": [85.5, 78.9, 70.7], "10 toy blocks": [78.4, 73.8, 61.3]},
    },
}

DISCLAIMER = (
    "The paper's numbers were measured in V-REP scenes (UR5 arm, RG2 gripper, "
    "DenseNet-121 Q-network, Detectron2 Mask R-CNN pretrained on COCO). This project "
    "runs a PyBullet re-implementation with its own objects, physics, camera, "
    "training budget and (often smaller) networks; the novel-object set stands in "
    "for YCB. Compare trends, not values."
)


def _paper_md(key: str) -> str:
    d = PAPER[key]
    lines = [f"*Paper ({d['source']}):*", ""]
    if "rows" in d:
        lines.append("| | " + " | ".join(d["columns"]) + " |")
        lines.append("|" + " --- |" * (len(d["columns"]) + 1))
        for name, vals in d["rows"].items():
            lines.append(f"| {name} | " + " | ".join(f"{v:.1f}" for v in vals) + " |")
    else:
        for k, v in d.items():
            if k != "source":
                lines.append(f"* {k}: {v}")
    return "\n".join(lines) + "\n"


def collect(run: Path) -> dict[str, list[tuple[Path, dict]]]:
    from lab.evaluation.output import load_json

    found: dict[str, list[tuple[Path, dict]]] = {"singulation": [], "grasp": [], "segmentation": []}
    for path in sorted((run / "eval").rglob("*.json")):
        try:
            r = load_json(path)
        except ValueError:
            continue
        if isinstance(r, dict) and r.get("kind") in found:
            found[r["kind"]].append((path, r))
    return found


def build_markdown(run: Path, out: Path) -> str:
    from lab.evaluation.output import grasp_table, plot_policies, plot_thresholds, segmentation_table, singulation_table

    found = collect(run)
    md = [f"# SaG report: {run.name}", "", f"> **Note.** {DISCLAIMER}", ""]
    md += ["## Singulation", ""]
    sing = [r for _, r in found["singulation"]]
    if sing:
        md.append(singulation_table(sing))
        fig = plot_policies(sing, out / "singulation-policies.png")
        md.append(f"![success averaged over p vs pushes]({fig.name})\n")
        for path, r in found["singulation"]:
            f = plot_thresholds(r, out / f"{path.stem}-thresholds.png")
            md.append(f"![{r['policy']}: success vs pushes per p]({f.name})\n")
    else:
        md.append("No singulation results in eval/ (`sag eval singulation --out runs/<id>/eval`).\n")
    md.append(_paper_md("singulation"))
    md += ["## Grasping", ""]
    if found["grasp"]:
        md.append(grasp_table([r for _, r in found["grasp"]]))
    else:
        md.append("No grasp results in eval/.\n")
    md.append(_paper_md("grasp"))
    md += ["## Segmentation", ""]
    if found["segmentation"]:
        for path, r in found["segmentation"]:
            md.append(f"From `{path.relative_to(run)}`:\n")
            md.append(segmentation_table(r))
    else:
        md.append("No segmentation results in eval/.\n")
    md.append("Toy blocks here: toy-10 (default) / toy-18 (cluttered).\n")
    md.append(_paper_md("segmentation_toy"))
    md.append("Novel objects here (novel-8 / novel-15) stand in for YCB.\n")
    md.append(_paper_md("segmentation_ycb"))
    md += ["## Run summary", ""]
    summary = run / "summary.txt"
    md.append("```\n" + (summary.read_text().rstrip() if summary.is_file() else "(no summary.txt)") + "\n```\n")
    md.append("Result files: " + ", ".join(f"`{p.relative_to(run)}`" for v in found.values() for p, _ in v) + "\n")
    return "\n".join(md)


def markdown_to_html(md: str, title: str) -> str:
    """A small converter for what :func:`build_markdown` writes (headings, tables, lists,
    images, code blocks, quotes, paragraphs)."""
    out, in_table, in_code, in_list = [], False, False, False
    for line in md.splitlines():
        if line.startswith("```"):
            out.append("</pre>" if in_code else "<pre>")
            in_code = not in_code
            continue
        if in_code:
            out.append(html.escape(line))
            continue
        if in_table and not line.startswith("|"):
            out.append("</table>")
            in_table = False
        if in_list and not line.startswith("* "):
            out.append("</ul>")
            in_list = False
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if all(set(c) <= set("- ") for c in cells):
                continue
            tag = "th" if not in_table else "td"
            if not in_table:
                out.append("<table>")
                in_table = True
            out.append("<tr>" + "".join(f"<{tag}>{_inline(c)}</{tag}>" for c in cells) + "</tr>")
        elif line.startswith("#"):
            n = len(line) - len(line.lstrip("#"))
            out.append(f"<h{n}>{_inline(line[n:].strip())}</h{n}>")
        elif line.startswith("!["):
            alt, src = line[2:].split("](", 1)
            out.append(f'<p><img src="{html.escape(src.rstrip(")"))}" alt="{html.escape(alt)}"></p>')
        elif line.startswith("> "):
            out.append(f"<blockquote>{_inline(line[2:])}</blockquote>")
        elif line.startswith("* "):
            if not in_list:
                out.append("<ul>")
                in_list = True
            out.append(f"<li>{_inline(line[2:])}</li>")
        elif line.strip():
            out.append(f"<p>{_inline(line)}</p>")
    if in_table:
        out.append("</table>")
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:"
        "collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 6px;font-size:13px}"
        "blockquote{background:#fff6e0;padding:.5em 1em;border-left:4px solid #e0a000}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{style}</style></head><body>\n" + "\n".join(out) + "\n</body></html>\n"
    )


def _inline(text: str) -> str:
    import re

    t = html.escape(text)
    t = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", t)
    t = re.sub(r"\*(.+?)\*", r"<i>\1</i>", t)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", t)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="sag report", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("run", help="runs/<id>")
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    run = Path(args.run)
    if not run.is_dir():
        print(f"sag report: no run folder {run}", file=sys.stderr)
        return 2
    out = run / "report"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    md = build_markdown(run, out)
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(markdown_to_html(md, f"SaG report {run.name}"))
    print(out / "report.md")
    print(out / "report.html")
    return 0


if __name__ == "__main__":
    sys.exit(main())
