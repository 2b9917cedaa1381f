"""Well-formed but wrong inputs are refused where they arrive, counted, and cost nothing else:
bodies whose fields or heightmaps do not fit the run, weights of another network."""

from __future__ import annotations

import dataclasses
import threading
from collections import deque
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from actors.main import Actor
from actors.sim import rewards
from sag.metrics import Metrics
from sag.qnet import NetConfig, SagQNet
from sag.replay_client import Sample, SampleInfo
from sag.types import Action
from sag.weights import state_dict_to_arrays
from sag.wire import REWARD_RANGE, ActionLimits, TransitionMsg, WireError, decode, encode, validate_transition_header


def _msg() -> TransitionMsg:
    from lab.bench.common import sized_transition_bytes

    return decode(sized_transition_bytes(5_000, seed=1, primitive="push"), TransitionMsg)


def bad_count(m: Metrics, reason: str) -> float:
    return sum(
        s.value
        for fam in m.registry.collect()
        if fam.name == "sag_bad_messages"
        for s in fam.samples
        if s.name.endswith("_total") and s.labels.get("reason") == reason
    )


@pytest.mark.parametrize(
    "change, reason",
    [
        (dict(action=Action("push", 10**6, 10**6, 0)), "bad_value"),
        (dict(action=Action("push", 1.0, 2, 0)), "bad_type"),
        (dict(action=Action("push", 1, 2, True)), "bad_type"),
        (dict(reward=3.0), "bad_value"),
        (dict(done=0), "bad_type"),
        (dict(stage=True), "bad_type"),
    ],
)
def test_a_body_that_does_not_fit_the_run_is_refused(change, reason):
    m = dataclasses.replace(_msg(), **change)
    with pytest.raises(WireError) as err:
        validate_transition_header(m, ActionLimits(16, 224))
    assert err.value.reason == reason


def test_sampled_heightmaps_of_another_size_are_refused():
    raw = encode(_msg())
    size = Sample(SampleInfo(1, 0.5, 1.0, 0, 1.0), raw, "push").transition().state.depth.shape[0]
    ok = Sample(SampleInfo(1, 0.5, 1.0, 0, 1.0), raw, "push", ActionLimits(16, size))
    assert ok.transition().state.depth.shape == (size, size)
    sample = dataclasses.replace(ok, limits=ActionLimits(16, 2 * size))  # the run's are larger
    with pytest.raises(WireError) as err:
        sample.transition()
    assert err.value.reason == "bad_shape"


def test_every_reward_case_lies_in_the_wire_range():
    values = [
        rewards.LOST_OBJECT_REWARD,
        rewards.GRASP_SUCCESS_REWARD,
        rewards.VPG_PUSH_REWARD,
        rewards.grasp_reward(False),
        -0.5,
        1.0,
        0.5,
        0.25,
        0.0,
    ]
    assert min(values) == REWARD_RANGE[0] and max(values) == REWARD_RANGE[1]


def test_weights_of_another_network_are_refused_and_counted():
    torch.manual_seed(0)
    net = SagQNet(NetConfig(trunk="small", heightmap_size=64, num_rotations=4))
    other = SagQNet(NetConfig(trunk="small", heightmap_size=64, num_rotations=4, small_width=8))
    before = {k: v.clone() for k, v in net.state_dict().items()}
    m = Metrics("actor")
    queue = [
        (5, state_dict_to_arrays(other.state_dict())),
        (6, {k: np.asarray(v) for k, v in net.state_dict().items() if "bias" not in k}),
    ]
    fake = SimpleNamespace(
        net=net,
        acting_version=0,
        weights=SimpleNamespace(poll=lambda: queue.pop(0) if queue else None, latest_announced=6, learner_step=0),
        mx=SimpleNamespace(m=m, version=SimpleNamespace(set=lambda v: None), lag=SimpleNamespace(set=lambda v: None)),
    )
    Actor._maybe_switch_weights(fake)  # other shapes
    Actor._maybe_switch_weights(fake)  # names missing
    assert fake.acting_version == 0 and bad_count(m, "weights_mismatch") == 2
    for k, v in net.state_dict().items():
        assert torch.equal(v, before[k]), k
    good = state_dict_to_arrays({k: v + 1 if v.is_floating_point() else v for k, v in before.items()})
    queue.append((7, good))
    Actor._maybe_switch_weights(fake)
    assert fake.acting_version == 7


def test_flow_control_with_a_string_for_a_flag_is_refused():
    from sag.bus import Message
    from sag.replay_client import TransitionWriter
    from sag.wire import FlowControl

    m = Metrics("actor")
    fake = SimpleNamespace(
        on_bad=m.bad_message,
        _flow={"push": False},
        _flow_at=0.0,
        _lock=threading.Lock(),
        _replay_incarnation=None,
        _unacked=deque(),
        _unacked_bytes=0,
        actor_id="a",
    )
    bad = [
        FlowControl(time=1.0, paused={"push": "false"}),
        FlowControl(time=1.0, paused={"push": 1}),
        FlowControl(time=1.0, checkpointed={"a": 1.0}),
        FlowControl(time=1.0, checkpointed={"a": True}),
        FlowControl(time=1.0, checkpointed={"a": -1}),
        FlowControl(time=1.0, incarnation=True),
    ]
    for fc in bad:
        TransitionWriter.on_flow(fake, Message("sag/t/replay/flow", encode(fc), {}))
    assert fake._flow == {"push": False} and bad_count(m, "bad_type") == len(bad)
    fresh = encode(FlowControl(time=1.0, paused={"push": True}))
    TransitionWriter.on_flow(fake, Message("sag/t/replay/flow", fresh, {}))
    assert fake._flow == {"push": True}


def _run(args: list[str]):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "sag.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    "args",
    [
        ["up", "--actors", "-1"],
        ["up", "--labelers", "-1"],
        ["up", "--duration", "-5"],
        ["up", "--duration", "0"],
        ["scale", "-2"],
        ["eval", "singulation", "--policy", "random", "--trials", "0"],
        ["soak", "--duration", "0"],
        ["soak", "--kill-every", "-60"],
        ["soak", "--actors", "0"],
        ["soak", "--labelers", "0"],
    ],
)
def test_commands_refuse_nonsense_counts(args):
    r = _run(args)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "below" in r.stderr or "above 0" in r.stderr


def test_a_missing_or_truncated_checkpoint_is_named_in_one_line(tmp_path):
    missing = tmp_path / "nope.pt"
    r = _run(["eval", "singulation", "--policy", "sag", "--checkpoint", str(missing)])
    assert r.returncode == 2 and "Traceback" not in r.stderr and f"{missing}: no such file" in r.stderr
    cut = tmp_path / "cut.pt"
    cut.write_bytes(b"\x00" * 100)
    (tmp_path / "cut.pt.sha256").write_text("0" * 64 + "\n")
    r = _run(["up", "--set", f"learner.init_from={cut}", "--duration", "5"])
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{cut}: checksum mismatch" in r.stderr and "learner.init_from" in r.stderr


def test_a_poison_frame_pair_is_dead_lettered_acked_and_counted(redis_server, tmp_path):
    """A well-formed pair whose images differ in size fails twice, then moves to the dead-letter
    stream with its reason; the worker lives on and labels the next pair."""
    import threading

    from conftest import wait_for
    from labeler.worker import LabelerMetrics, Worker
    from sag.sections.labeler import LabelerConfig
    from sag.store import FrameStream
    from test_fuzz import frame_pair

    good = frame_pair()
    poison = dataclasses.replace(
        good, frame_id="a-0-1", step=1, rgb_after=np.zeros((24, 32, 3), np.uint8)
    )  # twice the size
    producer = FrameStream(redis_server.config(), "poison")
    producer.ensure_group()
    producer.push(poison.frame_id, encode(poison))
    producer.push(good.frame_id, encode(good))
    lm = LabelerMetrics(Metrics("labeler"))
    worker = Worker(LabelerConfig(), FrameStream(redis_server.config(), "poison"), tmp_path, "l0", lm)
    stop = threading.Event()
    th = threading.Thread(target=worker.run, args=(stop,), daemon=True)
    th.start()
    try:
        assert wait_for(lambda: producer.length() == 0 and producer.pending() == 0, 60)
        dead = producer.r.xrange(producer.dead_key)
        assert len(dead) == 1
        fields = {k.decode(): v for k, v in dead[0][1].items()}
        assert fields["frame_id"] == b"a-0-1" and b"shape" in fields["reason"].lower()
        assert bad_count(lm.m, "poison_frame_pair") == 1
        manifest = (tmp_path / "l0" / "manifest.jsonl").read_text()
        assert '"a-0-0"' in manifest and "dead letter" in manifest
        assert th.is_alive()
    finally:
        stop.set()
        th.join(10)
        worker.close()


def test_frame_ids_stay_unique_when_an_actor_restarts():
    """Two lives of one actor id (a restart numbers its episodes from 0 again) give different
    frame ids for the same episode and step, so no label is overwritten."""
    from actors.sim.env import SagEnv
    from sag.sections.env import EnvConfig
    from sag.types import Stage

    ids = []
    for life in ("1a2b3c4d", "5e6f7a8b"):
        env = SagEnv(EnvConfig(num_objects=2, layout="scattered"), seed=0, actor_id="a0", incarnation=life)
        try:
            env.reset(Stage.SINGULATION)
            res = env.step(Action("push", 10, 10, 0))
            ids.append(res.frame_pair.frame_id)
            assert res.frame_pair.meta["incarnation"] == life
        finally:
            env.close()
    assert ids == ["a0-1a2b3c4d-0-0", "a0-5e6f7a8b-0-0"]


def test_replay_refuses_a_body_that_disagrees_with_its_header():
    """The header files the item, the body trains the learner: a body whose fields differ (a
    1 for True, another actor, a bigger reward) or that is no TransitionMsg is refused."""
    from lab.bench.common import sized_transition_bytes
    from sag.wire import Heartbeat, check_transition_body, encode_transition, parse_transition_header

    m = decode(sized_transition_bytes(5_000), TransitionMsg)
    body, header = encode_transition(m)
    h = parse_transition_header(header)
    check_transition_body(body, h)  # its own header
    for other in (
        dataclasses.replace(m, done=int(m.done)),
        dataclasses.replace(m, actor_id="evil"),
        dataclasses.replace(m, reward=m.reward + 0.5),
        dataclasses.replace(m, seq=m.seq + 1),
    ):
        with pytest.raises(WireError, match="disagree"):
            check_transition_body(encode(other), h)
    with pytest.raises(WireError):
        check_transition_body(encode(Heartbeat(role="actor", instance="0", time=1.0)), h)
    with pytest.raises(WireError):
        check_transition_body(body[:-5], h)
