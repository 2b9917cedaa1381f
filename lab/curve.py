"""``sag eval curve``: a training run's learning curve, its checkpoints evaluated on fixed trials.

    sag eval curve --run runs/stage1 --out results/stage1/curve --workers 2
    sag eval curve --run runs/stage1 --run runs/stage1-more --every 2 --out ...   # resumed runs

Every ``--every``-th checkpoint of the runs (in the order given: a run that resumed another's
checkpoint comes after it) is evaluated on the same trials (default: the 50 development
trials, ``actors/testcases/singulation-dev-6.jsonl``, never a reported result, so that
reading the curve never tunes to the test trials), scored as ``sag eval singulation`` scores
(all objects present, 8 pushes). Each point is placed by the transitions the actors had
published and the wall time of training when the learner wrote that checkpoint, both read
from the runs' ``history.jsonl`` and summed over the runs. Writes ``curve.json``,
``curve.md`` and ``curve.png`` (success at 6 and 10 cm against transitions and against wall
time, 95 % Wilson intervals); each checkpoint's trials are logged, so an interrupted curve
resumes.

    sag eval curve --run runs/stage1-x --last 3 --select results/.../x.pt --out DIR   # a checkpoint rule

``--select`` applies one rule to a run, the same for every row that uses it: of the checkpoints
evaluated (with ``--last N``, the run's last N), the one with the highest mean over p of the
success rates at 6-10 cm on these trials, the later one on a tie. It is copied to the path given,
with its ``.sha256``, and ``selected.json`` beside the curve says which and why. Reading the
development trials, never the test trials, so the rule cannot tune to a reported figure.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Sequence

from actors.sim.testcases import TESTCASE_DIR

DEV_TRIALS = TESTCASE_DIR / "singulation-dev-6.jsonl"
_CKPT = re.compile(r"^ckpt-(\d{10})\.pt$")
_BASE = re.compile(r"(?:resumed from \S+ at step|starts from \S+ \(stage \S+, step) (\d+)")
SHOWN_CM = ("6", "10")


def _monotonic(rows: list[dict], role: str, metric: str) -> list[tuple[float, float]]:
    """(t, value summed over the role's processes) with each process's counter resets undone."""
    last: dict[str, float] = {}
    offset: dict[str, float] = {}
    current: dict[str, float] = {}
    out = []
    for r in rows:
        if r.get("role") != role or metric not in r.get("values", {}):
            continue
        v, p = float(r["values"][metric]), r["proc"]
        if v < last.get(p, 0.0):  # the process restarted: its counter began again
            offset[p] = offset.get(p, 0.0) + last[p]
        last[p] = v
        current[p] = v + offset.get(p, 0.0)
        out.append((float(r["t"]), sum(current.values())))
    return out


def _first_at(series: list[tuple[float, float]], value: float) -> float | None:
    return next((t for t, v in series if v >= value), None)


def _at(series: list[tuple[float, float]], t: float) -> float:
    before = [v for ts, v in series if ts <= t]
    return before[-1] if before else 0.0


def run_progress(run: Path) -> dict[str, Any]:
    """Where each checkpoint of ``run`` was written: ``{step: (seconds, transitions)}`` within
    this run, and the run's totals (seconds, transitions)."""
    rows = []
    for line in (run / "history.jsonl").read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue  # a line cut by a kill
    if not rows:
        raise SystemExit(f"sag eval curve: {run}/history.jsonl has no rows")
    log = run / "logs" / "learner.log"
    found = _BASE.search(log.read_text()) if log.is_file() else None
    base = int(found.group(1)) if found else 0
    steps = _monotonic(rows, "learner", "sag_learner_steps_total")
    inserts = _monotonic(rows, "actor", "sag_actor_transitions_total")
    points = {}
    for path in sorted((run / "checkpoints").glob("ckpt-*.pt")):
        m = _CKPT.match(path.name)
        if not m:
            continue
        step = int(m.group(1))
        t = _first_at(steps, step - base)
        if t is None:  # the final checkpoint, written at the stop after the last history row
            t = float(rows[-1]["t"])
        points[step] = (path, t, _at(inserts, t))
    end = float(rows[-1]["t"])
    return {"points": points, "seconds": end, "transitions": _at(inserts, end)}


def plan(runs: Sequence[str], every: int, last: int = 0) -> list[dict[str, Any]]:
    """The checkpoints to evaluate, each with its cumulative transitions and wall time: every
    ``every``-th and the last, or with ``last`` > 0 the last ``last`` of them."""
    out, t0, n0 = [], 0.0, 0.0
    for run in runs:
        prog = run_progress(Path(run))
        for step, (path, t, n) in sorted(prog["points"].items()):
            out.append({"step": step, "checkpoint": str(path), "wall_s": round(t0 + t, 1), "transitions": int(n0 + n)})
        t0, n0 = t0 + prog["seconds"], n0 + prog["transitions"]
    if not out:
        raise SystemExit(f"sag eval curve: no checkpoints under {', '.join(runs)}")
    if last > 0:
        return out[-last:]
    keep = out[::every]
    if keep[-1] is not out[-1]:
        keep.append(out[-1])  # the last checkpoint always
    return keep


def plot(points: list[dict[str, Any]], path: Path, title: str, references: dict[str, dict] | None = None) -> None:
    """``references``: name -> a ``sag eval singulation`` result on the same trials, drawn as
    horizontal lines at its final rates."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, key, label in (
        (axes[0], "transitions", "transitions published"),
        (axes[1], "wall_s", "wall time of training (min)"),
    ):
        for p_cm, style in zip(SHOWN_CM, ("o-", "s--")):
            xs = [pt[key] / (60.0 if key == "wall_s" else 1.0) for pt in points]
            ys = [100 * pt["success"][p_cm]["rate"] for pt in points]
            lo = [100 * (pt["success"][p_cm]["rate"] - pt["success"][p_cm]["ci95"][0]) for pt in points]
            hi = [100 * (pt["success"][p_cm]["ci95"][1] - pt["success"][p_cm]["rate"]) for pt in points]
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt=style, capsize=3, label=f"p = {p_cm} cm")
        for (name, ref), color in zip((references or {}).items(), ("gray", "black", "brown")):
            for p_cm, style in zip(SHOWN_CM, (":", "-.")):
                rate = ref["summary"]["thresholds"][p_cm]["final"]["rate"]
                label_ref = f"{name}, p = {p_cm} cm" if ax is axes[0] else None
                ax.axhline(100 * rate, color=color, linestyle=style, linewidth=1, label=label_ref)
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("singulated after 8 pushes (%)")
    axes[0].set_ylim(-2, 102)
    axes[0].legend(loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(points: list[dict[str, Any]]) -> str:
    lines = ["| learner step | transitions | wall time (min) | 6 cm | 10 cm |", "| --- | --- | --- | --- | --- |"]
    for pt in points:
        cells = []
        for p_cm in SHOWN_CM:
            s = pt["success"][p_cm]
            cells.append(
                f"{s['k']}/{s['n']} = {100 * s['rate']:.0f} % [{100 * s['ci95'][0]:.0f}, {100 * s['ci95'][1]:.0f}]"
            )
        lines.append(f"| {pt['step']} | {pt['transitions']} | {pt['wall_s'] / 60:.1f} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines) + "\n"


ALL_CM = ("6", "7", "8", "9", "10")


def mean_over_p(pt: dict[str, Any]) -> float:
    """A point's mean success rate over p = 6-10 cm."""
    return sum(pt["success_all"][p]["k"] / pt["success_all"][p]["n"] for p in ALL_CM) / len(ALL_CM)


def select_best(points: list[dict[str, Any]]) -> dict[str, Any]:
    """The point with the highest :func:`mean_over_p` (the later step on a tie)."""
    if not points:
        raise ValueError("select_best: no points")
    return max(points, key=lambda pt: (round(mean_over_p(pt), 12), pt["step"]))


def write_selected(points: list[dict[str, Any]], folder: Path, target: str, trials_path: str) -> dict[str, Any]:
    """Copy :func:`select_best`'s checkpoint to ``target`` (+ ``.sha256``); ``selected.json``."""
    import hashlib
    import shutil

    best = select_best(points)
    dest = Path(target)
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(best["checkpoint"], dest)
    digest = hashlib.sha256(dest.read_bytes()).hexdigest()
    Path(f"{dest}.sha256").write_text(digest + "\n")
    doc = {
        "rule": "the highest mean success over p = 6-10 cm on the trials below, the later step on a tie",
        "trials_file": trials_path,
        "candidates": [{"step": pt["step"], "mean_over_p": mean_over_p(pt)} for pt in points],
        "selected": {"step": best["step"], "checkpoint": best["checkpoint"], "copied_to": str(dest), "sha256": digest},
    }
    (folder / "selected.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def curve(
    runs: Sequence[str],
    out: str,
    every: int = 1,
    trials_file: str | None = None,
    trials: int | None = None,
    workers: int = 1,
    config: str | None = None,
    sets: Sequence[str] = (),
    push_mask: str = "none",
    references: Sequence[str] = (),
    last: int = 0,
    select: str = "",
) -> dict[str, Any]:
    """Evaluate the planned checkpoints (resuming their trial logs) and write the curve;
    ``references``: ``NAME=JSON`` results on the same trials, drawn as lines; ``last``: only the
    last N checkpoints; ``select``: copy the best of them there (:func:`write_selected`)."""
    from lab.evaluation.policies import PolicySpec
    from lab.evaluation.singulation import evaluate

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    trials_path = str(trials_file or DEV_TRIALS)
    points = plan(runs, every, last)
    for pt in points:
        log = folder / f"trials-{pt['step']:010d}.jsonl"
        spec = PolicySpec("sag", pt["checkpoint"], push_mask=push_mask)
        result = evaluate(spec, trials_path, trials, workers, config, sets, log_path=str(log), resume=True)
        pt["success_all"] = {p: result["summary"]["thresholds"][p]["final"] for p in ALL_CM}
        pt["success"] = {p: pt["success_all"][p] for p in SHOWN_CM}
        pt["object_lost"] = result["summary"]["object_lost"]
    doc = {
        "kind": "curve",
        "runs": list(runs),
        "trials_file": trials_path,
        "every": every,
        "last": last,
        "push_mask": push_mask,
        "points": points,
    }
    refs = {}
    for item in references:
        name, _, path = item.partition("=")
        refs[name] = json.loads(Path(path).read_text())
        if Path(refs[name].get("trials_file", "")).name != Path(trials_path).name:
            raise SystemExit(f"sag eval curve: {path} was not run on {trials_path}")
    doc["references"] = {n: {p: r["summary"]["thresholds"][p]["final"] for p in SHOWN_CM} for n, r in refs.items()}
    if select:
        doc["selected"] = write_selected(points, folder, select, trials_path)["selected"]
    (folder / "curve.json").write_text(json.dumps(doc, indent=1) + "\n")
    (folder / "curve.md").write_text(table(points))
    plot(
        points,
        folder / "curve.png",
        f"Stage I learning curve on {Path(trials_path).name} (n = {points[-1]['success']['6']['n']} per point)",
        refs,
    )
    return doc
