"""Rows of several training runs each: the runs' own rates, pooled, and tested two ways.

One training run's attempts are not independent draws of its row's skill: two runs of one recipe
with other seeds can differ by far more than a Wilson interval over 1,000 attempts (two VPG runs'
first 1,000 grasp attempts, for example, at 72 % and 46 %). So a row here is several runs, each read from its
``sag eval attempts`` result (``window``: the last N attempts, or ``first``: the first N from scratch):

- each run's rate, the rows' mean and range of them;
- the pooled rate (all the runs' attempts) with its Wilson interval;
- against a reference row, one-sided both ways: Fisher's exact test on the pooled attempts, which
  treats attempts as independent and so overstates what a few runs show, and the exact
  permutation test on the runs' rates (every split of the runs into two rows of their sizes; the
  statistic the difference of the rows' mean rates), which treats the run as the unit. With three
  runs a row the permutation test cannot go below 1 / C(6, 3) = 0.05.

    sag eval runs --row vpg=A/attempts.json,B/attempts.json --row sim=C/attempts.json,... \\
        --window first --against vpg --out table.md

The same rows of ``sag eval clear`` results (each run's checkpoint on the same clutter trials)
compare by ``--window completion`` or ``grasp_success``.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Sequence

from lab.evaluation.output import load_json
from lab.evaluation.stats import fisher_greater, rate


ATTEMPT_WINDOWS = ("first", "window")  #: of a ``sag eval attempts`` result
CLEAR_RATES = ("completion", "grasp_success")  #: of a ``sag eval clear`` result (its summary)
WINDOWS = ATTEMPT_WINDOWS + CLEAR_RATES


def load_row(spec: str, window: str) -> tuple[str, list[tuple[str, dict]]]:
    """``NAME=JSON[,JSON...]`` -> (name, [(path, that rate)]); refuses a result of the wrong kind
    for ``window`` or one that lacks it."""
    name, sep, paths = spec.partition("=")
    if not sep or not name or not paths:
        raise ValueError(f"--row {spec!r}: NAME=JSON[,JSON...]")
    runs = []
    for path in paths.split(","):
        res = load_json(path)
        if window in CLEAR_RATES:
            if not isinstance(res, dict) or res.get("kind") != "clear":
                raise ValueError(f"--row {name}: {path}: not a sag eval clear result (--window {window})")
            runs.append((path, res["summary"][window]))
            continue
        if not isinstance(res, dict) or res.get("what") != "training-attempts":
            raise ValueError(f"--row {name}: {path}: not a sag eval attempts result")
        w = res.get(window)
        if not w:
            why = f"started from {res['init_from']}" if res.get("init_from") else "too few attempts or none recorded"
            raise ValueError(f"--row {name}: {path}: no {window!r} window ({why})")
        runs.append((path, w))
    return name, runs


def permutation_greater(a: Sequence[float], b: Sequence[float]) -> float:
    """Exact one-sided permutation p of mean(a) - mean(b) over every split of a + b."""
    pooled, na, nb = list(a) + list(b), len(a), len(b)
    total = sum(pooled)

    def diff(sum_a: float) -> float:
        return sum_a / na - (total - sum_a) / nb

    observed = diff(sum(a))
    sums = [sum(pooled[i] for i in idx) for idx in itertools.combinations(range(na + nb), na)]
    return sum(diff(x) >= observed - 1e-12 for x in sums) / len(sums)


def summarize(rows: list[tuple[str, list[tuple[str, dict]]]], against: str | None) -> dict:
    out = {}
    for name, runs in rows:
        k, n = sum(w["k"] for _, w in runs), sum(w["n"] for _, w in runs)
        rates = [w["rate"] for _, w in runs]
        out[name] = {
            "runs": [{"path": p, **{key: w[key] for key in ("k", "n", "rate")}} for p, w in runs],
            "pooled": rate(k, n),
            "mean": sum(rates) / len(rates),
            "min": min(rates),
            "max": max(rates),
        }
    if against is not None:
        if against not in out:
            raise ValueError(f"--against {against!r}: not one of the rows ({', '.join(out)})")
        ref = out[against]
        for name, row in out.items():
            if name == against:
                continue
            a, b = row["pooled"], ref["pooled"]
            ra, rb = [r["rate"] for r in row["runs"]], [r["rate"] for r in ref["runs"]]
            row["against"] = {
                "row": against,
                "fisher_greater": fisher_greater(a["k"], a["n"], b["k"], b["n"]),
                "fisher_less": fisher_greater(b["k"], b["n"], a["k"], a["n"]),
                "permutation_greater": permutation_greater(ra, rb),
                "permutation_less": permutation_greater(rb, ra),
            }
    return out


def table(summary: dict, window: str, against: str | None) -> str:
    what = {
        "first": "Grasp success over the first attempts from scratch of each training run",
        "window": "Grasp success over the last attempts of each training run",
        "completion": "Completion of each run's checkpoint on the clutter trials (sag eval clear)",
        "grasp_success": "Grasp success of each run's checkpoint on the clutter trials (sag eval clear)",
    }[window]
    lines = [
        f"{what} (`sag eval runs --window {window}`)",
        "",
        "| row | runs | each run | mean of the runs | pooled (95 % Wilson) |"
        + (
            f" p > {against}: Fisher (pooled) / permutation (runs) | p < {against}: Fisher / permutation |"
            if against
            else ""
        ),
        "| --- | --- | --- | --- | --- |" + (" --- | --- |" if against else ""),
    ]
    for name, row in summary.items():
        each = ", ".join(f"{100 * r['rate']:.1f} %" for r in row["runs"])
        p = row["pooled"]
        line = (
            f"| {name} | {len(row['runs'])} | {each} | {100 * row['mean']:.1f} % | "
            f"{p['k']}/{p['n']} = {100 * p['rate']:.1f} % [{100 * p['ci95'][0]:.1f}, {100 * p['ci95'][1]:.1f}] |"
        )
        if against:
            t = row.get("against")
            if t:
                line += f" {t['fisher_greater']:.3g} / {t['permutation_greater']:.3g} |"
                line += f" {t['fisher_less']:.3g} / {t['permutation_less']:.3g} |"
            else:
                line += " - | - |"
        lines.append(line)
    return "\n".join(lines) + "\n"


def plot(rows: list[tuple[str, list[tuple[str, dict]]]], out: Path, span: int = 200, upto: int = 1000) -> Path | None:
    """Each run's success over its previous ``span`` attempts up to ``upto`` (from the
    ``history.jsonl`` beside its attempts.json, as ``first1000.sh collect`` leaves it), one
    colour a row; None when no run has its history beside it."""
    from lab.evaluation.attempts import cumulative, window
    from sag.history import load

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    drawn = False
    for colour, (name, runs) in zip(itertools.cycle([f"C{i}" for i in range(10)]), rows):
        for j, (path, _) in enumerate(runs):
            hist = Path(path).parent / "history.jsonl"
            if not hist.exists():
                continue
            points = cumulative(load(hist))
            xs, ys = [], []
            for i, (_, a, _) in enumerate(points):
                w = window(points, span, i)
                if w is not None and a <= upto + span:
                    xs.append(a)
                    ys.append(100 * w["rate"])
            ax.plot(xs, ys, color=colour, alpha=0.8, label=name if j == 0 else None)
            drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set(
        xlabel="grasp attempts from scratch",
        ylabel=f"success over the previous {span} (%)",
        ylim=(0, 100),
        title="grasp-only training, one line a run",
    )
    ax.axvline(upto, color="grey", lw=0.8, ls="--")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def main(row_specs: Sequence[str], window: str, against: str | None, out: str | None, png: str | None = None) -> str:
    rows = [load_row(spec, window) for spec in row_specs]
    names = [name for name, _ in rows]
    if len(set(names)) != len(names):
        raise ValueError(f"--row names repeat: {', '.join(names)}")
    summary = summarize(rows, against)
    text = table(summary, window, against)
    if out:
        import json

        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
        Path(out).with_suffix(".json").write_text(
            json.dumps({"window": window, "against": against, "rows": summary}, indent=1)
        )
    if png and plot(rows, Path(png)) is None:
        raise ValueError(f"--plot {png}: no run has its history.jsonl beside its attempts.json")
    return text
