"""The large-margin term over a run, by quarters of its learner steps, from its history.jsonl.

    python results/stage1/experiments/margin/terms.py results/stage1/experiments/margin/history.jsonl

Prints, for each quarter: the margin term per learner step (``sag_learner_demo_margin_total``),
the demonstrations' share of the trained samples (``sag_learner_demo_samples_total`` over
``batch_size`` samples a step) and the term per demonstration (their ratio, times the batch); then
the learner's last recorded time (the training's wall time). Works on any run's history; a run
without the margin prints only the wall time.
"""

from __future__ import annotations

import json
import sys


def main(path: str, batch: int = 8) -> None:
    rows = []
    for line in open(path):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # a line cut by a kill
            continue
    learner = [r for r in rows if r.get("role") == "learner" and "sag_learner_steps_total" in r["values"]]
    pts = [
        (
            r["values"]["sag_learner_steps_total"],
            r["values"].get("sag_learner_demo_margin_total"),
            r["values"].get("sag_learner_demo_samples_total"),
        )
        for r in learner
    ]
    if pts and pts[-1][1] is not None:
        q = len(pts) // 4
        for i in range(4):
            a, b = pts[i * q], pts[min((i + 1) * q, len(pts) - 1)]
            steps = max(1.0, b[0] - a[0])
            per_step, share = (b[1] - a[1]) / steps, (b[2] - a[2]) / (batch * steps)
            per_demo = (b[1] - a[1]) * batch / (b[2] - a[2]) if b[2] > a[2] else float("nan")
            print(
                f"steps {a[0]:5.0f}-{b[0]:5.0f}: margin per step {per_step:.3f}, "
                f"demonstrations {100 * share:.1f} % of samples, margin per demonstration {per_demo:.2f}"
            )
    print(f"learner's last record: {learner[-1]['t'] / 60:.1f} min, step {learner[-1]['values']['sag_learner_steps_total']:.0f}")


if __name__ == "__main__":
    main(sys.argv[1])
