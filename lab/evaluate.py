"""``sag eval``: the paper's evaluations (section 5) on the simulated scenes.

    sag eval singulation --policy heuristic --trials 200 --workers 2 --out results/
    sag eval singulation --policy sag --checkpoint runs/<id>/checkpoints/ckpt-....pt --q-filter mask_all
    sag eval grasp --policy heuristic --objects 6 --attempts 100 --segmenter components
    sag eval clear --policy sag --checkpoint results/stage2/sag-stage2.pt --mode sag --push-mask inside
    sag eval segmentation --checkpoint SaG=runs/<id>/labels/maskrcnn.pt --baseline components
    sag eval plot --results SaG=a.json "VPG push-only=b.json" --out fig.png --table fig.md
    sag eval compare SaG=a.json VPG=b.json      # successes per p, one-sided Fisher exact tests
    sag eval curve --run runs/stage1 --out results/stage1/curve --workers 2   # learning curve

Each writes a JSON result (seeds included), a Markdown table with 95 % Wilson intervals
and, for singulation, PNG plots (success vs pushes per threshold; mean over thresholds).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Sequence

from sag.cli_common import positive_int, refuse_unusable_file


def _policy_args(p: argparse.ArgumentParser) -> None:
    from lab.evaluation.policies import POLICIES, PUSH_MASKS, Q_FILTERS
    from lab.evaluation.views import VIEW_SETS

    p.add_argument(
        "--policy",
        choices=POLICIES,
        required=True,
        help="random / heuristic (scripted), oracle (ground-truth lookahead planner) "
        "or sag (a learner checkpoint, greedy)",
    )
    p.add_argument(
        "--candidates", type=positive_int, default=16, help="pushes the oracle simulates before each of its pushes"
    )
    p.add_argument("--checkpoint", default="", help="learner checkpoint for --policy sag")
    p.add_argument(
        "--grasp-checkpoint",
        default="",
        help="--policy sag: a second checkpoint whose GraspNet chooses the grasps (--checkpoint's PushNet "
        "the pushes; VPG's separate push and grasp networks)",
    )
    p.add_argument(
        "--ensemble",
        action="append",
        default=[],
        metavar="CHECKPOINT",
        help="--policy sag: another checkpoint (another run of the recipe) whose PushNet Q-maps are averaged "
        "with --checkpoint's before the greedy push (repeatable)",
    )
    p.add_argument(
        "--push-views",
        choices=tuple(VIEW_SETS),
        default="none",
        help="--policy sag: also average the push Q-maps of test-time views of the state: flip (the mirror "
        "image), shift (moved by half a Q cell, 4 views), flip-shift (8 views); lab/evaluation/views.py",
    )
    p.add_argument(
        "--q-filter",
        choices=Q_FILTERS,
        default="none",
        help="mask_all = SaG-maskall (Q kept on h_t), mask_one = SaG-maskone (on m_t); with --push-mask, "
        "the pushes whose stroke meets that mask",
    )
    p.add_argument(
        "--push-mask",
        choices=PUSH_MASKS,
        default="none",
        help="movable: the network's greedy push among those that can move something; inside: "
        "those whose stroke also ends 5 cm inside the edge; contact: inside, and the finger meets an object "
        "within 3 cm (the checkpoint's actor.push_mask in training)",
    )
    p.add_argument("--device", default="cpu", help="torch device of the network")
    p.add_argument(
        "--config", metavar="FILE", help="YAML whose env section is used " "(default deploy/configs/cpu.yaml)"
    )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="env.FIELD=VALUE",
        help="override one configuration value (repeatable)",
    )
    p.add_argument("--workers", type=positive_int, default=1, help="worker processes (spawn)")
    p.add_argument("--seed", type=int, default=0, help="base seed (per-trial seeds go in the JSON)")
    p.add_argument("--json", metavar="FILE", help="write the JSON result here")
    p.add_argument("--out", metavar="DIR", help="write JSON, Markdown table and plots here")


def _parser() -> argparse.ArgumentParser:
    from actors.sim.pushes import PUSH_MASKS as PUSH_MASKS_CHOICES

    p = argparse.ArgumentParser(
        prog="sag eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("singulation", help="success vs pushes for p = 6..10 cm (Stage I)")
    _policy_args(s)
    s.add_argument("--trials", type=positive_int, default=None, help="first N trials (default: all 200)")
    s.add_argument(
        "--trials-file", default=None, help="JSON-lines test cases " "(default actors/testcases/singulation-6.jsonl)"
    )
    s.add_argument("--max-pushes", type=positive_int, default=8)
    s.add_argument(
        "--resume",
        action="store_true",
        help="keep the trials already logged in "
        "--out/singulation-<policy>.trials.jsonl by the same policy, checkpoint contents, env and "
        "push budget (same seeds and run key) and run the rest",
    )
    g = sub.add_parser("grasp", help="top-down grasp success (Stage II; scattered layout unless --layout)")
    _policy_args(g)
    g.add_argument("--objects", type=int, choices=(6, 10), default=6)
    g.add_argument("--attempts", type=positive_int, default=50, help="grasp attempts counted (the last N)")
    g.add_argument("--warmup", type=int, default=0, help="attempts run before the counted ones")
    g.add_argument(
        "--segmenter",
        default="components",
        help='components ("initial"), none (VPG: h_t = 0), ground-truth, or a Mask '
        'R-CNN checkpoint path ("SaG fine-tuned")',
    )
    g.add_argument("--episodes", type=int, default=None, help="parallel episode streams (default: --workers)")
    g.add_argument(
        "--layout",
        choices=("scattered", "random", "pile", "packed"),
        default="scattered",
        help="start layout of every episode: scattered (Stage II, the default) or random (VPG's clutter drop); "
        "the gripper and objects with --set env.gripper=rg2 --set env.object_set=vpg-blocks",
    )
    c = sub.add_parser(
        "clear",
        help="clear the table (Stage III, VPG's completion / grasp success / action efficiency)",
        description="Clear the table on committed clutter trials (VPG's test): push while d(G) > 0 and "
        "grasp when singulated (--mode sag, Stage III), grasp only, or let the policy pick push or grasp at "
        "every step (--mode vpg: a network takes the higher max Q); a run ends when the table is clear, "
        "an object is lost, --max-actions actions were taken or more than --max-failures grasps in a row "
        "failed. Reports completion, grasp success and action efficiency (lab/evaluation/clear.py).",
    )
    _policy_args(c)
    c.add_argument("--trials", type=positive_int, default=None, help="first N trials (default: all)")
    c.add_argument(
        "--trials-file", default=None, help="JSON-lines clutter trials (default actors/testcases/clear-6.jsonl)"
    )
    c.add_argument("--mode", choices=("sag", "grasp-only", "vpg"), default="sag")
    c.add_argument(
        "--max-actions",
        type=positive_int,
        default=None,
        help="actions per run (default 3 x objects + env.max_pushes)",
    )
    c.add_argument("--max-failures", type=int, default=10, help="VPG: give up after more than N failed grasps in a row")
    qr = sub.add_parser(
        "qrank",
        help="diagnostic: does a checkpoint's push Q rank pushes? (simulated candidates, dev trials)",
        description="Before each greedy push of --policy sag, simulate --candidates uniform pushes of its "
        "push mask, its greedy push and the heuristic's plan, score them with the oracle's ground-truth score, "
        "and report the Spearman correlation of Q with that score (lab/evaluation/qrank.py).",
    )
    _policy_args(qr)
    qr.add_argument("--trials", type=positive_int, default=20, help="first N trials")
    qr.add_argument(
        "--trials-file", default=None, help="default actors/testcases/singulation-dev-6.jsonl (development)"
    )
    qr.add_argument("--max-pushes", type=positive_int, default=8)
    qr.add_argument("--push-candidates", type=positive_int, default=16, help="uniform pushes simulated per state")
    m = sub.add_parser("segmentation", help="COCO AP and overlap/boundary P/R/F on the test scenes")
    m.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="[NAME=]PATH",
        help="Mask R-CNN checkpoint (repeatable, NAME=PATH for the comparison table)",
    )
    m.add_argument("--scenes", default="toy-10,toy-18,novel-8,novel-15")
    m.add_argument(
        "--baseline", action="append", default=[], choices=("components",), help="also evaluate this baseline"
    )
    m.add_argument("--limit", type=int, default=None, help="first N scenes of each set")
    m.add_argument(
        "--score-thresh",
        type=float,
        default=0.05,
        help="Mask R-CNN score threshold for AP (low, so the ranking counts)",
    )
    m.add_argument("--prf-thresh", type=float, default=0.5, help="score threshold of the masks that P/R/F match")
    m.add_argument("--config", metavar="FILE")
    m.add_argument("--device", default="cpu")
    m.add_argument("--json", metavar="FILE")
    m.add_argument("--out", metavar="DIR")
    pl = sub.add_parser("plot", help="Fig. bs: mean success vs pushes, one line per result")
    pl.add_argument(
        "--results",
        nargs="+",
        required=True,
        metavar="[NAME=]JSON",
        help="singulation results; NAME= labels one in the plot and the table",
    )
    pl.add_argument("--out", required=True, metavar="PNG")
    pl.add_argument("--table", metavar="MD", help="also write the combined Markdown table")
    c = sub.add_parser(
        "compare",
        help="successes of two singulation results (per threshold), two grasp results, two clear "
        "results on the same trials (completion, grasp success) or two training-attempt windows "
        "(sag eval attempts), with one-sided Fisher exact p-values both ways",
    )
    c.add_argument("a", metavar="[NAME=]JSON")
    c.add_argument("b", metavar="[NAME=]JSON")
    c.add_argument("--out", metavar="MD", help="also write the Markdown table here")
    at = sub.add_parser(
        "attempts",
        help="grasp success over a training run's last N attempts (the paper's Table ablation2 metric)",
        description="Grasp success over the last --last grasp attempts of a training run, from the "
        "actors' counters in runs/<id>/history.jsonl (lab/evaluation/attempts.py); the window is made "
        "of whole recordings, so it holds --last attempts or a few more, each counted exactly.",
    )
    at.add_argument(
        "--run", action="append", required=True, metavar="DIR", help="run folder (repeatable, in training order)"
    )
    at.add_argument("--last", type=positive_int, default=1000, help="attempts in the window")
    at.add_argument(
        "--first",
        type=positive_int,
        default=1000,
        help="also the run's first N attempts from scratch (the paper's 'trained for 1000 epochs', "
        "one attempt per epoch); none for a run started from a checkpoint",
    )
    at.add_argument("--out", metavar="DIR", help="attempts.json, attempts.md, attempts.png")
    at.add_argument("--name", default="", help="this run's label in the plot's legend")
    at.add_argument(
        "--reference",
        action="append",
        default=[],
        metavar="NAME=JSON",
        help="another row's attempts.json, drawn beside this one in attempts.png (repeatable)",
    )
    from lab.evaluation.runs import WINDOWS

    rs = sub.add_parser(
        "runs",
        help="rows of several training runs each (their sag eval attempts results): each run, pooled, "
        "and one-sided Fisher (pooled attempts) and permutation (runs) tests against a row",
        description="Rows of several training runs each (lab/evaluation/runs.py): each run's rate over its "
        "first (or last) attempts, the rows' mean and pooled rate, and against --against one-sided Fisher "
        "tests on the pooled attempts and exact permutation tests on the runs' rates (the run as the unit).",
    )
    rs.add_argument(
        "--row", action="append", required=True, metavar="NAME=JSON[,JSON...]", help="a row and its runs (repeatable)"
    )
    rs.add_argument(
        "--window",
        choices=WINDOWS,
        default="first",
        help="first: the first N attempts from scratch; window: the last N (sag eval attempts results); "
        "completion, grasp_success: of sag eval clear results",
    )
    rs.add_argument("--against", metavar="NAME", help="the row the others are tested against")
    rs.add_argument("--out", metavar="MD", help="also write the table here (and its .json beside it)")
    rs.add_argument(
        "--plot",
        metavar="PNG",
        help="each run's success over its previous 200 attempts, from the history.jsonl beside its attempts.json",
    )
    cv = sub.add_parser("curve", help="a training run's learning curve: its checkpoints on fixed trials")
    cv.add_argument(
        "--run",
        action="append",
        required=True,
        metavar="DIR",
        help="run folder (runs/<id>; repeatable, in training order for resumed runs)",
    )
    cv.add_argument("--out", required=True, metavar="DIR", help="curve.json, curve.md, curve.png and trial logs")
    cv.add_argument("--every", type=positive_int, default=1, help="evaluate every N-th checkpoint (and the last)")
    cv.add_argument(
        "--last", type=positive_int, default=0, help="evaluate only the last N checkpoints (not with --every)"
    )
    cv.add_argument(
        "--select",
        default="",
        metavar="PATH",
        help="copy the evaluated checkpoint with the highest mean success over p = 6-10 cm here (+ .sha256; "
        "selected.json in --out says which)",
    )
    cv.add_argument(
        "--trials-file",
        default=None,
        help="JSON-lines test cases (default: the 50 development trials, singulation-dev-6.jsonl)",
    )
    cv.add_argument("--trials", type=positive_int, default=None, help="first N trials of the file")
    cv.add_argument("--workers", type=positive_int, default=1, help="worker processes (spawn)")
    cv.add_argument("--config", metavar="FILE", help="YAML whose env section is used")
    cv.add_argument("--set", dest="sets", action="append", default=[], metavar="env.FIELD=VALUE")
    cv.add_argument(
        "--push-mask",
        choices=PUSH_MASKS_CHOICES,
        default="none",
        help="as sag eval singulation --push-mask (the run's actor.push_mask)",
    )
    cv.add_argument(
        "--reference",
        action="append",
        default=[],
        metavar="NAME=JSON",
        help="a singulation result on the same trials (e.g. the heuristic's), drawn as lines",
    )
    return p


def _named(item: str) -> tuple[str, dict]:
    """``NAME=PATH`` or ``PATH`` -> (label, singulation result)."""
    from lab.evaluation.output import load_json

    name, sep, path = item.partition("=")
    if not sep or Path(item).is_file():  # a plain path (that may hold "=")
        name, path = "", item
    result = load_json(path)
    return name or result.get("policy", path), result


def _same_trials(na: str, ra: dict, nb: str, rb: dict) -> tuple[dict, dict, str]:
    """Two singulation results restricted to the trials both ran, by (name, seed): a Fisher
    test compares rates on the same trials or not at all. Returns the two results (re-aggregated
    when they had to be cut) and a note line ("" when they ran the same trials)."""
    from lab.evaluation.singulation import aggregate

    def key(t: dict) -> tuple[str, int]:
        return str(t.get("name")), int(t.get("seed", -1))

    ka, kb = [key(t) for t in ra["trials"]], [key(t) for t in rb["trials"]]
    if set(ka) == set(kb):
        return ra, rb, ""
    common = set(ka) & set(kb)
    if not common:
        raise SystemExit(f"sag eval compare: {na} and {nb} share no trial (by name and seed): other trials")
    if ra.get("max_pushes") != rb.get("max_pushes"):
        raise SystemExit(f"sag eval compare: {na} and {nb} ran other push budgets")

    def cut(r: dict) -> dict:
        trials = [t for t in r["trials"] if key(t) in common]
        return dict(r, trials=trials, summary=aggregate(trials, r["max_pushes"]))

    note = f"On the {len(common)} trials both ran ({na}: {len(ka)}, {nb}: {len(kb)}).\n\n"
    return cut(ra), cut(rb), note


def compare(a: str, b: str) -> str:
    """The Markdown table of ``sag eval compare``."""
    from lab.evaluation.stats import fisher_greater

    (na, ra), (nb, rb) = _named(a), _named(b)
    kinds = {ra.get("kind"), rb.get("kind")}
    if kinds == {"grasp"}:  # one rate each
        sa, sb = ra["summary"], rb["summary"]
        return (
            "\n".join(
                [
                    f"| objects | {na} | {nb} | p-value {na} > {nb} | p-value {nb} > {na} |",
                    "| --- | --- | --- | --- | --- |",
                    f"| {ra['objects']} / {rb['objects']} | {sa['k']}/{sa['n']} | {sb['k']}/{sb['n']} | "
                    f"{fisher_greater(sa['k'], sa['n'], sb['k'], sb['n']):.3f} | "
                    f"{fisher_greater(sb['k'], sb['n'], sa['k'], sa['n']):.3f} |",
                ]
            )
            + "\n"
        )
    wa, wb = ra.get("what") == "training-attempts", rb.get("what") == "training-attempts"
    if wa or wb:  # success over the last training attempts (sag eval attempts)
        if not (wa and wb):
            raise SystemExit(f"sag eval compare: {na} and {nb} must both be training-attempt windows")
        rows = [("last attempts", ra["window"], rb["window"])]
        if ra.get("first") and rb.get("first"):  # both from scratch: the paper's 1000 epochs
            rows.append(("first attempts", ra["first"], rb["first"]))
        return _rate_table(na, nb, rows, "window")
    if kinds == {"clear"}:  # completion and grasp success on the same clutter trials
        if ra.get("trials_file") != rb.get("trials_file"):
            raise SystemExit(
                f"sag eval compare: {na} and {nb} ran on other trials "
                f"({ra.get('trials_file')} / {rb.get('trials_file')})"
            )
        sa, sb = ra["summary"], rb["summary"]
        rows = [(key.replace("_", " "), sa[key], sb[key]) for key in ("completion", "grasp_success")]
        return _rate_table(na, nb, rows, "rate")
    if kinds != {"singulation"}:
        raise SystemExit(
            f"sag eval compare: {na} and {nb} must both be singulation, grasp, clear or training-attempt results"
        )
    ra, rb, note = _same_trials(na, ra, nb, rb)
    lines = [f"| p | {na} | {nb} | p-value {na} > {nb} | p-value {nb} > {na} |", "| --- | --- | --- | --- | --- |"]
    for p_cm, ta in ra["summary"]["thresholds"].items():
        tb = rb["summary"]["thresholds"].get(p_cm)
        if tb is None:
            continue
        fa, fb = ta["final"], tb["final"]
        lines.append(
            f"| {p_cm} cm | {fa['k']}/{fa['n']} | {fb['k']}/{fb['n']} | "
            f"{fisher_greater(fa['k'], fa['n'], fb['k'], fb['n']):.3f} | "
            f"{fisher_greater(fb['k'], fb['n'], fa['k'], fa['n']):.3f} |"
        )
    return note + "\n".join(lines) + "\n"


def _rate_table(na: str, nb: str, rows: list[tuple[str, dict, dict]], what: str) -> str:
    """One-sided Fisher tests of ``k / n`` rates, both ways, one row per measured rate."""
    from lab.evaluation.stats import fisher_greater

    lines = [f"| {what} | {na} | {nb} | p-value {na} > {nb} | p-value {nb} > {na} |", "| --- | --- | --- | --- | --- |"]
    for label, a, b in rows:
        lines.append(
            f"| {label} | {a['k']}/{a['n']} = {100 * a['k'] / max(a['n'], 1):.1f} % | "
            f"{b['k']}/{b['n']} = {100 * b['k'] / max(b['n'], 1):.1f} % | "
            f"{fisher_greater(a['k'], a['n'], b['k'], b['n']):.3f} | "
            f"{fisher_greater(b['k'], b['n'], a['k'], a['n']):.3f} |"
        )
    return "\n".join(lines) + "\n"


def _spec(args):
    from lab.evaluation.policies import PolicySpec

    if args.policy == "sag":
        refuse_unusable_file("sag eval", args.checkpoint, "--checkpoint")
        # every other checkpoint that acts on the same state must read its channels
        others = [("--grasp-checkpoint", args.grasp_checkpoint, "grasp checkpoint")] if args.grasp_checkpoint else []
        others += [(f"--ensemble {path}", path, "ensemble checkpoint") for path in args.ensemble]
        for flag, path, _ in others:
            refuse_unusable_file("sag eval", path, flag.split()[0])
        if args.checkpoint and others:
            from lab.evaluation.policies import load_network, pair_problem

            mine = load_network(args.checkpoint)[1]
            for flag, path, what in others:
                problem = pair_problem(mine, load_network(path)[1], what)
                if problem:
                    print(f"sag eval: {flag}: {problem}", file=sys.stderr)
                    raise SystemExit(2)
    try:
        return PolicySpec(
            args.policy,
            args.checkpoint,
            args.q_filter,
            zero_mask=getattr(args, "segmenter", "") == "none",
            device=args.device,
            candidates=args.candidates,
            push_mask=args.push_mask,
            grasp_checkpoint=args.grasp_checkpoint,
            push_ensemble=tuple(args.ensemble),
            push_views=args.push_views,
        )
    except ValueError as e:
        print(f"sag eval: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def trials_file_problem(path: str) -> str:
    """Why a ``--trials-file`` cannot be read ("" when it can, or when none is given). Trial files
    are data committed without a ``.sha256`` sidecar (``actors/testcases/``); checkpoints have one."""
    if not path:
        return ""
    if not os.path.isfile(path):
        return f"{path}: no such file"
    if not os.access(path, os.R_OK):
        return f"{path}: not readable"
    return ""


def _finish(result: dict, args, stem: str) -> int:
    from lab.evaluation.output import table_for, write_all

    written = write_all(result, args.json, args.out, stem)
    print(table_for(result))
    for k, v in written.items():
        print(f"{k}: {v}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    from sag.config import ConfigError

    try:
        return _run(args)
    except ConfigError as exc:  # a --set or --config the env / network cannot take
        print(f"sag eval {args.what}: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    if args.what == "singulation":
        from lab.evaluation.singulation import evaluate

        spec = _spec(args)
        result = evaluate(
            spec,
            args.trials_file,
            args.trials,
            args.workers,
            args.config,
            args.sets,
            args.seed,
            args.max_pushes,
            log_path=str(Path(args.out) / f"singulation-{spec.label}.trials.jsonl") if args.out else None,
            resume=args.resume,
        )
        return _finish(result, args, f"singulation-{spec.label}")
    if args.what == "grasp":
        from lab.evaluation.grasp import evaluate

        spec = _spec(args)
        result = evaluate(
            spec,
            args.objects,
            args.attempts,
            args.segmenter,
            args.workers,
            args.config,
            args.sets,
            args.seed,
            args.warmup,
            args.episodes,
            args.layout,
        )
        return _finish(result, args, f"grasp-{spec.label}-{result['segmenter_label']}-{args.objects}")
    if args.what == "clear":
        from lab.evaluation.clear import evaluate

        if args.max_failures < 0:
            print("sag eval clear: --max-failures must be >= 0", file=sys.stderr)
            return 2
        problem = trials_file_problem(args.trials_file)
        if problem:
            print(f"sag eval: --trials-file: {problem}", file=sys.stderr)
            return 2
        spec = _spec(args)
        result = evaluate(
            spec,
            args.trials_file,
            args.trials,
            args.workers,
            args.config,
            args.sets,
            args.seed,
            args.mode,
            args.max_actions,
            args.max_failures,
        )
        stem = Path(result["trials_file"]).stem
        return _finish(result, args, f"clear-{spec.label}-{args.mode}-{stem}")
    if args.what == "runs":
        from lab.evaluation import runs

        try:
            print(runs.main(args.row, args.window, args.against, args.out, args.plot), end="")
        except (OSError, ValueError) as exc:
            print(f"sag eval runs: {exc}", file=sys.stderr)
            return 2
        return 0
    if args.what == "attempts":
        from lab.evaluation import attempts
        from lab.evaluation.output import load_json

        try:
            result = attempts.evaluate(args.run, args.last, args.first)
            refs = []
            for item in args.reference:
                label, sep, path = item.partition("=")
                if not sep or not label:
                    raise ValueError(f"--reference {item!r}: NAME=JSON")
                ref = load_json(path)
                if ref.get("what") != "training-attempts":
                    raise ValueError(f"--reference {path}: not a sag eval attempts result")
                refs.append((label, ref))
        except (OSError, ValueError) as exc:
            print(f"sag eval attempts: {exc}", file=sys.stderr)
            return 2
        print(attempts.table(result))
        for k, v in attempts.write(result, args.out, args.name, refs).items():
            print(f"{k}: {v}")
        return 0
    if args.what == "qrank":
        from lab.evaluation.qrank import evaluate

        spec = _spec(args)
        if spec.name != "sag":
            print("sag eval qrank: --policy sag --checkpoint FILE", file=sys.stderr)
            return 2
        result = evaluate(
            spec,
            args.trials_file,
            args.trials,
            args.workers,
            args.config,
            args.sets,
            args.seed,
            args.max_pushes,
            args.push_candidates,
        )
        return _finish(result, args, f"qrank-{Path(spec.checkpoint).stem}")
    if args.what == "segmentation":
        from lab.evaluation.segmentation import evaluate

        if not args.checkpoint and not args.baseline:
            print("sag eval segmentation: give --checkpoint and/or --baseline components", file=sys.stderr)
            return 2
        result = evaluate(
            args.checkpoint,
            args.scenes.split(","),
            args.baseline,
            args.limit,
            args.score_thresh,
            args.prf_thresh,
            args.config,
            args.device,
        )
        return _finish(result, args, "segmentation")
    if args.what == "curve":
        from lab.curve import curve

        if args.last and args.every != 1:
            print("sag eval curve: --last and --every exclude each other", file=sys.stderr)
            return 2

        doc = curve(
            args.run,
            args.out,
            args.every,
            args.trials_file,
            args.trials,
            args.workers,
            args.config,
            args.sets,
            args.push_mask,
            args.reference,
            args.last,
            args.select,
        )
        print((Path(args.out) / "curve.md").read_text(), end="")
        print(f"points: {len(doc['points'])}; {args.out}/curve.png")
        if args.select:
            sel = doc["selected"]
            print(f"selected: step {sel['step']} -> {sel['copied_to']} (sha256 {sel['sha256'][:12]})")
        return 0
    if args.what == "compare":
        table = compare(args.a, args.b)
        if args.out:
            Path(args.out).write_text(table)
        print(table, end="")
        return 0
    from lab.evaluation.output import plot_policies, singulation_table

    named = [_named(item) for item in args.results]
    results = [dict(r, policy=name) for name, r in named]
    bad = [item for item, r in zip(args.results, results) if r.get("kind") != "singulation"]
    if bad:
        print(f"sag eval plot: not singulation results: {bad}", file=sys.stderr)
        return 2
    print(plot_policies(results, args.out))
    table = singulation_table(results)
    if args.table:
        Path(args.table).write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
