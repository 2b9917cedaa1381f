"""``sag labeler experiment --quick``: the segmentation comparison end to end, tiny, for real
(PyBullet scenes and frame pairs, DIS flow, the classifier, normalized cut, Mask R-CNN
training and pycocotools evaluation)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sag.sections.labeler import LabelerConfig
from lab.segmentation_experiment import LABEL_ONLY, QUICK, VARIANTS, labels_table, run


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> tuple[Path, dict]:
    import torch

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("experiment")
    return out, run(out, LabelerConfig(), QUICK, limit=1)


def test_every_step_writes_its_outputs(quick_run):
    out, steps = quick_run
    accepted = {v: r["accepted"] for v, r in steps["labels"]["variants"].items()}
    trained = [v for v in VARIANTS if accepted[v] > 0]  # a variant without labels trains nothing
    assert "sag-noopf" in trained
    for name in [
        "initial.pt",
        "classifier.pt",
        "labels.json",
        "segmentation.json",
        "segmentation.md",
        "summary.json",
        "labels.md",
    ] + [f"{v}.pt" for v in trained]:
        assert (out / name).exists(), name
    for v in set(VARIANTS) - set(trained):
        assert not (out / f"{v}.pt").exists() and steps["finetune"][v]["checkpoint"] is None
    pairs = list((out / "pairs").glob("*.sagmsg"))
    labels = steps["labels"]
    # the classifier's episodes are not labelled: the two sets split the pairs
    assert len(pairs) == labels["pairs"] + labels["classifier_pairs"] and labels["pairs"] >= 2
    result = json.loads((out / "segmentation.json").read_text())
    names = [m["name"] for m in result["methods"]]
    assert names == ["components", "initial", *trained]
    for m in result["methods"]:
        r = m["per_set"]["novel-8"]
        assert r["images"] == 1 and 0.0 <= r["overlap"]["f"] <= 1.0


def test_labels_are_scored_against_the_simulator(quick_run):
    _, steps = quick_run
    v = steps["labels"]["variants"]
    assert set(v) == set(VARIANTS + LABEL_ONLY)
    # the push masks (motion cues) of these seeded pushes overlap the moved object (a mask
    # on the wrong object scores 0; tests/test_masks.py holds the 0.8 IoU single-object case).
    # 0.29 here since pushes start on free table and move what they meet, often two objects
    # at once (the segmentation issue owns label quality)
    assert v["sag-noopf"]["accepted"] >= 1 and v["sag-noopf"]["mean_iou"] > 0.25
    assert v["sag-ncut"]["pairs"] == v["sag"]["pairs"]  # the paper's push masks, scored on the same pairs
    assert v["sag-carried"]["masks"] >= v["sag"]["masks"]
    # the ceilings label exactly the images SaG labels: oracle-sag one simulator mask per SaG
    # label (each exactly one object's), oracle every visible object
    assert v["oracle-sag"]["accepted"] == v["oracle"]["accepted"] == v["sag"]["accepted"]
    assert v["oracle-sag"]["masks"] == v["sag"]["masks"] <= v["oracle"]["masks"]
    if v["sag"]["accepted"]:
        assert v["oracle-sag"]["mean_best_iou"] == pytest.approx(1.0)
        assert v["oracle"]["masks"] > v["oracle"]["accepted"]  # 4 objects in each scene
    table = labels_table(steps["labels"])
    assert "| sbi |" in table and "ROC AUC" in table


def test_a_rerun_resumes_without_redoing_steps(quick_run):
    out, _ = quick_run
    before = {p: p.stat().st_mtime_ns for p in out.glob("*.pt")}
    steps = run(out, LabelerConfig(), QUICK, limit=1)
    assert all(r.get("skipped") or r["checkpoint"] is None for r in steps["finetune"].values())
    assert {p: p.stat().st_mtime_ns for p in out.glob("*.pt")} == before


def test_export_writes_half_precision_copies_that_the_table_scores(quick_run, tmp_path):
    import torch

    from sag.integrity import verified_bytes

    out, _ = quick_run
    steps = run(out, LabelerConfig(), QUICK, limit=1, export=str(tmp_path / "ckpt"))
    names = {spec.split("=", 1)[0] for spec in steps["exported"]}
    assert "initial" in names and names <= {"initial", *steps["finetune"]}
    for spec in steps["exported"]:
        path = spec.split("=", 1)[1]
        verified_bytes(path)  # its .sha256 matches
        state = torch.load(path, weights_only=True)["state_dict"]
        floats = [v for v in state.values() if v.is_floating_point()]
        assert floats and all(v.dtype == torch.float16 for v in floats)
    scored = Path(steps["evaluation"]["json"]).read_text()
    assert all(spec.split("=", 1)[1] in scored for spec in steps["exported"])  # the copies were scored


def test_experiment_changes_are_typed_and_checked():
    from lab.segmentation_experiment import parse_changes

    got = parse_changes(["ignore_unlabelled=false", "episode_stage=singulation", "episodes=7", "scene_sets=a,b"])
    assert got == {"ignore_unlabelled": False, "episode_stage": "singulation", "episodes": 7, "scene_sets": ("a", "b")}
    assert parse_changes(["ignore_unlabelled=1"]) == {"ignore_unlabelled": True}
    for bad in ("ignore_unlabelled=maybe", "episode_stage=grasping", "nosuchfield=1"):
        with pytest.raises(ValueError):
            parse_changes([bad])
