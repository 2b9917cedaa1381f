"""Coverage-guided fuzzing of the wire format and every network handler (atheris).

Install the optional extra and run from the repository root::

    pip install .[fuzz]            # atheris==3.0.0 (needs clang/libFuzzer on some platforms)
    python fuzz/fuzz_wire.py -atheris_runs=200000 fuzz/corpus/   # corpus folder optional

The first input byte picks the target, the rest is the payload:
``decode`` (any kind), replay's transition / sample / priority handlers, the
learner's weights query handler (payload as ``version``/``chunk`` parameters),
the actor's weights-announcement handler and the labeler's ``Worker.process``.
A target may reject its input (a WireError counted in sag_bad_messages_total,
or BusError from a query handler); any other exception is a bug and atheris
stops with the input that caused it.  The hypothesis tests in
tests/test_fuzz.py cover the same handlers without atheris.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import atheris  # noqa: E402

with atheris.instrument_imports():
    from sag import wire
    from sag.bus import BusError, Message

from sag.metrics import Metrics  # noqa: E402


def _targets():
    from sag.sections.labeler import LabelerConfig
    from labeler.worker import LabelerMetrics, Worker
    from sag.sections.replay import ReplayConfig, TableConfig
    from replay.server import ReplayMetrics, ReplayServer
    from sag.store import Entry
    from sag.variables import WeightsClient, WeightsServer
    from test_fuzz import FakeBus
    import numpy as np

    replay = ReplayServer(
        ReplayConfig(
            tables=(TableConfig(name="push", min_size_to_sample=1), TableConfig(name="grasp", min_size_to_sample=1)),
            checkpoint_period_s=3600,
        ),
        FakeBus(),
        ReplayMetrics(Metrics("replay")),
        "",
    )
    srv = WeightsServer(FakeBus())
    srv.publish({"w": np.ones(4, np.float32)}, stage=1, learner_step=0)
    cli = WeightsClient(FakeBus())
    worker = Worker(LabelerConfig(), None, Path(tempfile.mkdtemp()), "fuzz", LabelerMetrics(Metrics("labeler")))

    def decode_any(data: bytes) -> None:
        try:
            wire.decode(data)
        except wire.WireError:
            pass

    def weights_query(data: bytes) -> None:
        text = data.decode("utf-8", errors="replace")
        version, _, chunk = text.partition(";")
        try:
            srv._handle(Message("k", b"", {"version": version, "chunk": chunk}))
        except BusError:
            pass

    def sample(data: bytes) -> None:
        try:
            replay._on_sample(Message("k", data, {}))
        except BusError:
            pass

    def label(data: bytes) -> None:
        try:
            wire.decode(data, wire.FramePair)
        except wire.WireError:
            worker.process(Entry("0-0", "fuzz", data))  # only rejected pairs: labelling real ones is slow

    return [
        decode_any,
        lambda d: replay._on_transition(Message("k", d, {})),
        sample,
        lambda d: replay._on_priorities(Message("k", d, {})),
        weights_query,
        lambda d: cli._on_announce(Message("k", d, {})),
        label,
    ]


TARGETS = []


def test_one_input(data: bytes) -> None:
    if not TARGETS:
        TARGETS.extend(_targets())
    if not data:
        return
    TARGETS[data[0] % len(TARGETS)](bytes(data[1:]))


def main() -> None:
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
