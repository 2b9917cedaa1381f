"""Grasp success over a training run's own attempts (the paper's Table "ablation2" metric).

The paper reports its grasp-only policies as "success over the last 1,000 attempts" of
training. The actors count every grasp they execute (``sag_actor_grasp_attempts_total``) and
every success (``sag_actor_grasp_success_total``); ``sag up`` records both for every actor
each ``run.history_every_s`` in ``runs/<id>/history.jsonl`` (``sag.history``). The window is
therefore made of whole recordings: it starts at the latest recording that leaves at least
``last`` attempts after it, so it holds ``last`` attempts or a few more, and both counts are
exact for the attempts it holds (the reported n is the window's, not ``last``). Exploration is
included, as in the paper's training curves.

The paper trains its grasp-only rows "from scratch for 1000 epochs" and reports "the last 1000
attempts": read with one grasp attempt per epoch (VPG's training loop executes one action per
iteration), those are all of the run's attempts, the learning included. ``first`` is that
reading: the attempts from the run's start to the first recording that holds at least ``first``
of them, counted exactly because the actors' counters start at 0 with the run. It is only a
from-scratch figure for a run that did not start from a checkpoint (``learner.init_from`` in the
first run's ``config.yaml``); for one that did, it is ``None``.

    sag eval attempts --run runs/grasp-vpg --last 1000 --first 1000 --out DIR
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

from lab.evaluation.stats import rate

ATTEMPTS = "sag_actor_grasp_attempts_total"
SUCCESSES = "sag_actor_grasp_success_total"


def cumulative(rows: list[dict]) -> list[tuple[float, float, float]]:
    """``(t, attempts, successes)`` summed over the actors at each recording (monotone across
    restarts, ``sag.history.series``); recordings without the attempts counter are skipped."""
    from sag.history import series

    ta, va = series(rows, "actor", ATTEMPTS)
    ts, vs = series(rows, "actor", SUCCESSES)
    succ = dict(zip(ts, vs))
    return [(t, a, succ[t]) for t, a in zip(ta, va) if t in succ]


def window(points: list[tuple[float, float, float]], last: int, end: int | None = None) -> dict | None:
    """The attempts of the shortest whole-recording window ending at ``points[end]`` that holds at
    least ``last`` attempts; None when the run has fewer."""
    if not points:
        return None
    end = len(points) - 1 if end is None else end
    t1, a1, s1 = points[end]
    for j in range(end, -1, -1):
        t0, a0, s0 = points[j]
        if a1 - a0 >= last:
            k, n = int(round(s1 - s0)), int(round(a1 - a0))
            return {"t_start_s": t0, "t_end_s": t1, "attempts_before": int(round(a0)), **rate(k, n)}
    if a1 >= last:  # the window starts before the first recording (a run recorded from 0)
        return {"t_start_s": 0.0, "t_end_s": t1, "attempts_before": 0, **rate(int(round(s1)), int(round(a1)))}
    return None


def first_window(points: list[tuple[float, float, float]], first: int) -> dict | None:
    """The attempts from the start (0) to the first recording holding at least ``first`` of them;
    None when the run has fewer."""
    for t, a, s in points:
        if a >= first:
            return {"t_start_s": 0.0, "t_end_s": t, "attempts_before": 0, **rate(int(round(s)), int(round(a)))}
    return None


def started_from_checkpoint(run: str) -> str:
    """The ``learner.init_from`` of a run folder's ``config.yaml`` ("" when none or no config)."""
    path = Path(run) / "config.yaml"
    if not path.exists():
        return ""
    import yaml

    cfg = yaml.safe_load(path.read_text())
    learner = cfg.get("learner") if isinstance(cfg, dict) else None
    return str(learner.get("init_from") or "") if isinstance(learner, dict) else ""


def evaluate(runs: Sequence[str], last: int, first: int = 1000) -> dict:
    """The last-``last`` window of the (resumed) runs, in order, the curve of such windows, and the
    first ``first`` attempts of the first run when it started from scratch."""
    points: list[tuple[float, float, float]] = []
    offset_t = offset_a = offset_s = 0.0
    for run in runs:
        path = Path(run) / "history.jsonl"
        if not path.exists():
            raise FileNotFoundError(f"{path}: no history (was the run started by `sag up`?)")
        from sag.history import load

        pts = cumulative(load(path))
        points += [(offset_t + t, offset_a + a, offset_s + s) for t, a, s in pts]
        if pts:
            offset_t, offset_a, offset_s = points[-1]
    if not points or points[-1][1] <= 0:
        raise ValueError(f"{', '.join(runs)}: no grasp attempts recorded ({ATTEMPTS})")
    curve = []
    for i in range(len(points)):
        w = window(points, last, i)
        if w is not None and (not curve or points[i][1] - curve[-1]["attempts"] >= last / 4):
            curve.append({"attempts": int(round(points[i][1])), "minutes": points[i][0] / 60.0, **w})
    init_from = started_from_checkpoint(runs[0])
    return {
        "what": "training-attempts",
        "runs": list(runs),
        "last": last,
        "first_n": first,
        "init_from": init_from,
        "first": None if init_from else first_window(points, first),
        "attempts": int(round(points[-1][1])),
        "successes": int(round(points[-1][2])),
        "window": window(points, last),
        "curve": curve,
    }


def table(result: dict) -> str:
    lines = [
        f"Grasp success over a training run's attempts (whole history recordings; every attempt the "
        f"actors made, exploratory ones too if the run explored), runs {', '.join(result['runs'])}",
        "",
        "| attempts in all | window | attempts | successes | success (95 % Wilson) |",
        "| --- | --- | --- | --- | --- |",
    ]
    rows = [(f"the last {result['last']}", result["window"], result["last"])]
    if "first_n" in result:  # results written before the first window existed have none
        rows.append((f"the first {result['first_n']}", result["first"], result["first_n"]))
    for i, (label, w, n) in enumerate(rows):
        if w is None:
            resumed = i == 1 and result.get("init_from")
            why = f"started from {result['init_from']}" if resumed else f"fewer than {n} attempts"
            lines.append(f"| {result['attempts']} | {label} | {why} | - | - |")
            continue
        lo, hi = w["ci95"]
        end = w["attempts_before"] + w["n"]
        lines.append(
            f"| {result['attempts']} | {label} | {w['attempts_before'] + 1}-{end} (n = {w['n']}) | "
            f"{w['k']} | {100 * w['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] |"
        )
    return "\n".join(lines) + "\n"


def plot(result: dict, out: Path, name: str = "", references: Sequence[tuple[str, dict]] = ()) -> Path | None:
    """The sliding window's curve (and each reference result's, another row measured the same way)."""
    if not result["curve"]:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, res in [(name, result), *references]:
        c = res["curve"]
        x = [p["attempts"] for p in c]
        ax.plot(x, [100 * p["rate"] for p in c], marker="o", label=label or None)
        ax.fill_between(x, [100 * p["ci95"][0] for p in c], [100 * p["ci95"][1] for p in c], alpha=0.2)
    if references:
        ax.legend(loc="lower right")
    ax.set(
        xlabel="grasp attempts in training",
        ylabel=f"success over the previous {result['last']} (%)",
        ylim=(0, 100),
        title="grasp success during training",
    )
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def write(
    result: dict, out_dir: str | None, name: str = "", references: Sequence[tuple[str, dict]] = ()
) -> dict[str, str]:
    if not out_dir:
        return {}
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    (d / "attempts.json").write_text(json.dumps(result, indent=1))
    (d / "attempts.md").write_text(table(result))
    written = {"json": str(d / "attempts.json"), "table": str(d / "attempts.md")}
    png = plot(result, d / "attempts.png", name, references)
    if png:
        written["plot"] = str(png)
    return written
