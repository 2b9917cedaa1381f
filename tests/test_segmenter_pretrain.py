"""`sag labeler pretrain`: the schedule, the flips, a quick run that resumes where it stopped
(real PyBullet scenes, real torch), the half-precision export, and refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lab.segmenter_pretrain import QUICK, PretrainConfig, _flip, lr_factor, main, parse_changes
from sag.integrity import verified_bytes
from sag.maskrcnn import load_checkpoint

torch.set_num_threads(1)


def test_schedule_warms_up_then_decays_to_zero():
    cfg = PretrainConfig(iterations=1000, warmup=100)
    f = [lr_factor(i, cfg) for i in range(1001)]
    assert f[0] == pytest.approx(1e-3) and f[100] == pytest.approx(1.0)
    assert all(a < b for a, b in zip(f[:100], f[1:101]))  # warm-up rises
    assert all(a >= b for a, b in zip(f[100:], f[101:]))  # the cosine falls
    assert f[550] == pytest.approx(0.5) and f[1000] == pytest.approx(0.0, abs=1e-12)


def test_flip_moves_boxes_with_masks():
    img = torch.zeros(3, 4, 6)
    masks = torch.zeros(1, 4, 6, dtype=torch.uint8)
    masks[0, 0:2, 0:3] = 1
    img[:, 0:2, 0:3] = 1.0
    target = {"boxes": torch.tensor([[0.0, 0.0, 3.0, 2.0]]), "labels": torch.tensor([1]), "masks": masks}
    seen = set()
    for seed in range(20):
        out_img, out = _flip(img, target, np.random.default_rng(seed))
        ys, xs = torch.nonzero(out["masks"][0], as_tuple=True)
        box = [float(xs.min()), float(ys.min()), float(xs.max()) + 1, float(ys.max()) + 1]
        assert out["boxes"][0].tolist() == box  # the box still bounds the flipped mask
        assert torch.equal(out_img[0] > 0, out["masks"][0] > 0)
        seen.add(tuple(box))
    assert len(seen) == 4  # none, horizontal, vertical, both
    assert target["boxes"][0].tolist() == [0.0, 0.0, 3.0, 2.0]  # the input is left as it was


def test_parse_changes_types_and_refusals():
    assert parse_changes(["iterations=7", "flip=false", "layouts=pile,random", "lr=0.01"]) == {
        "iterations": 7,
        "flip": False,
        "layouts": ("pile", "random"),
        "lr": 0.01,
    }
    for bad in (["nope=1"], ["iterations"], ["flip=maybe"], ["iterations=1.5"]):
        with pytest.raises(ValueError):
            parse_changes(bad)


@pytest.mark.slow
def test_quick_run_resumes_and_exports(tmp_path, capsys):
    out = tmp_path / "seg"
    base = ["--quick", "--out", str(out), "--threads", "1"]
    # first run: 2 of 4 iterations, then stop (the state saved every 2)
    assert main(base + ["--exp", "iterations=4", "--exp", "eval_every=4", "--minutes", "1e-9"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["iteration"] == 1 and "checkpoint" not in first  # one iteration fits any budget
    assert not (out / "initial.pt").exists()
    partial = tmp_path / "partial.pt"
    assert (
        main(base + ["--exp", "iterations=4", "--exp", "eval_every=4", "--minutes", "1e-9", "--export", str(partial)])
        == 0
    )
    assert json.loads(capsys.readouterr().out)["iteration"] == 2
    verified_bytes(partial)
    assert load_checkpoint(str(partial))[1]["iterations"] == 2 and load_checkpoint(str(partial))[1]["of"] == 4
    # a rerun resumes at iteration 1 and finishes
    export = tmp_path / "export" / "seg-half.pt"
    args = base + ["--exp", "iterations=4", "--exp", "eval_every=4", "--export", str(export)]
    assert main(args) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["iteration"] == 4 and second["iterations_this_run"] == 2
    curve = json.loads((out / "curve.json").read_text())
    assert [c["iteration"] for c in curve] == [4]
    assert set(curve[0]["ap"]) == {"AP50", "AP75", "AP"}
    assert (out / "curve.png").stat().st_size > 0
    verified_bytes(export)
    half = torch.load(export, weights_only=True)["state_dict"]
    assert all(v.dtype == torch.float16 for v in half.values() if v.is_floating_point())
    model, meta = load_checkpoint(str(export))
    full = torch.load(out / "initial.pt", weights_only=True)["state_dict"]
    assert meta["variant"] == QUICK.variant and meta["iterations"] == 4
    for k, v in model.state_dict().items():  # the export loads back as the full-precision model, rounded
        assert v.dtype == full[k].dtype and torch.allclose(v.float(), full[k].float(), rtol=1e-2, atol=1e-3)
    # another recipe in the same folder is refused (exit 2), not mixed in; past the warm-up
    # (QUICK: 1 iteration) even the total is fixed
    assert main(base + ["--exp", "iterations=5"]) == 2
    assert "holds another recipe" in capsys.readouterr().err


@pytest.mark.slow
def test_the_total_may_change_during_the_warm_up_only(tmp_path, capsys):
    out = tmp_path / "seg"
    base = ["--quick", "--out", str(out), "--threads", "1", "--exp", "warmup=3", "--exp", "eval_every=100"]
    assert main(base + ["--exp", "iterations=6", "--minutes", "1e-9"]) == 0  # stops at iteration 1 of 6
    assert main(base + ["--exp", "iterations=4", "--minutes", "1e-9"]) == 0  # 1 < warm-up 3: allowed
    assert json.loads((out / "pretrain.json").read_text())["iterations"] == 4
    capsys.readouterr()
    assert main(base + ["--exp", "iterations=4", "--minutes", "1e-9"]) == 0  # now at 3: warm-up over
    assert main(base + ["--exp", "iterations=5"]) == 2
    assert "holds another recipe" in capsys.readouterr().err


@pytest.mark.slow
def test_a_second_phase_starts_from_a_checkpoint_on_vpg_blocks_too(tmp_path, capsys):
    """``init_from``: the model starts from a checkpoint's weights (not random ones), and
    ``object_sets`` draws the scenes' object set; the novel set (the held-out domain), unknown sets,
    a missing file and a checkpoint of another recipe are refused."""
    first = tmp_path / "first.pt"
    assert main(["--quick", "--out", str(tmp_path / "a"), "--threads", "1", "--export", str(first)]) == 0
    capsys.readouterr()
    base = ["--quick", "--out", str(tmp_path / "b"), "--threads", "1", "--exp", "iterations=1"]
    args = base + ["--exp", f"init_from={first}", "--exp", "object_sets=toy-blocks,vpg-blocks", "--exp", "lr=0"]
    assert main(args) == 0
    capsys.readouterr()
    start, _ = load_checkpoint(str(first))
    after, meta = load_checkpoint(str(tmp_path / "b" / "initial.pt"))
    assert meta["init_from"] == str(first) and meta["object_sets"] == "toy-blocks,vpg-blocks"
    # lr 0 (the warm-up's first step: lr x 1e-3 x 0): the weights stay those of the checkpoint
    key = next(k for k, v in start.state_dict().items() if v.is_floating_point() and v.dim() == 4)
    assert torch.allclose(start.state_dict()[key].float(), after.state_dict()[key].float(), atol=1e-3)
    sets = json.loads((tmp_path / "b" / "datasets" / "train" / "complete.json").read_text())
    assert sets["images"] >= 1
    for bad in (["--exp", "object_sets=novel"], ["--exp", "object_sets=toy-blocks,foo"]):
        with pytest.raises(SystemExit):
            main(base + bad)
    with pytest.raises(SystemExit):
        main(base + ["--exp", f"init_from={tmp_path / 'missing.pt'}"])
    other = ["--quick", "--out", str(tmp_path / "c"), "--threads", "1", "--exp", "min_size=200"]
    assert main(other + ["--exp", f"init_from={first}"]) == 2
    assert "not this recipe's" in capsys.readouterr().err


def test_the_supervised_ceiling_draws_novel_objects_of_the_train_split_only(tmp_path, monkeypatch):
    """``object_sets=novel-train`` (the supervised ceiling of fine-tuning, not an initial
    segmenter): its scenes hold novel objects, drawn from the train split, never the test split."""
    import dataclasses

    import actors.sim.env as envmod
    from lab.segmenter_pretrain import NOVEL_TRAIN, QUICK, render_dataset

    drawn = []
    real = envmod.sample_spec

    def spy(object_set, split, rng):
        drawn.append((object_set, split))
        return real(object_set, split, rng)

    monkeypatch.setattr(envmod, "sample_spec", spy)
    pcfg = dataclasses.replace(QUICK, object_sets=(NOVEL_TRAIN,), min_objects=2, max_objects=3)
    assert render_dataset(tmp_path / "coco", 2, 0, pcfg, None) >= 1
    assert drawn and set(drawn) == {("novel", "train")}
