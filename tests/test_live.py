"""``hil run --live``: a run's channels on a Foxglove WebSocket server while it runs, read
by a WebSocket client (tests/foxglove_client.py) and compared with the run's own log."""

from __future__ import annotations

import asyncio
import threading
from collections import defaultdict
from dataclasses import replace

import pytest
from foxglove_client import FoxgloveClient, until
from mcap.reader import make_reader
from plan_text import plan_toml

from hil.bench.config import load_bench
from hil.bench.execute import execute
from hil.cli import main
from hil.logs.live import LiveView
from hil.logs.reader import iter_messages
from hil.plans.plan_file import load_plan

ONE_CASE = plan_toml("live-one-case", """\
[[case]]
name = "nominal"
nz = 1.0
vdc = 28.0
strokes = ["extend"]
""", settle_s=0.1)


class ClientThread:
    """A Foxglove client on its own thread and event loop, subscribed to everything,
    collecting what arrives until ``close``."""

    def __init__(self, port: int):
        self.port = port
        self.client: FoxgloveClient | None = None
        self.subscribed = threading.Event()
        self._done: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self._thread.start()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._done = asyncio.Event()
        self.client = await FoxgloveClient.connect(self.port)
        await self.client.subscribe_all()
        self.subscribed.set()
        await self._done.wait()
        await self.client.close()

    def received(self) -> int:
        return len(self.client.messages) if self.client else 0

    def close(self) -> None:
        if self._loop is not None and self._done is not None:
            self._loop.call_soon_threadsafe(self._done.set)
        self._thread.join(30)


def _per_topic(items) -> dict[str, list]:
    out: dict[str, list] = defaultdict(list)
    for topic, t_ns, msg in items:
        out[topic].append((t_ns, msg))
    return dict(out)


def test_live_channels_match_the_log_message_for_message(tmp_path):
    plan_path = tmp_path / "one.toml"
    plan_path.write_text(ONE_CASE)
    cfg = load_bench(None)
    cfg = replace(cfg, simulation=replace(cfg.simulation, fidelity="averaged"))
    # Room for the whole run in both queues: this test is about content, not overflow.
    live = LiveView(port=0, capacity=1 << 20, backlog=1 << 20).start()
    viewer = ClientThread(live.port)
    try:
        assert viewer.subscribed.wait(30)
        assert live.wait_for_viewer(30)
        outcome = execute(load_plan(plan_path), cfg, out_dir=tmp_path / "logs",
                          log_tee=live.offer)
        live.stop()  # publishes what is still queued
        logged = list(iter_messages(outcome.log_path))
        asyncio.run(until(lambda: viewer.received() >= len(logged), timeout_s=120))
    finally:
        live.stop()
        viewer.close()
    assert outcome.passed and len(outcome.results) == 1, outcome.summary()
    assert live.dropped == 0 and live.published == len(logged) > 10_000
    client = viewer.client
    got = [(m.topic, m.log_time_ns, m.msg) for m in client.messages]
    # Message for message, topic by topic, in the order the run wrote them.
    assert _per_topic(got) == _per_topic(logged)
    # Every channel of the log, declared with the log's encoding, schema name and schema.
    with open(outcome.log_path, "rb") as f:
        summary = make_reader(f).get_summary()
    recorded = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name,
                          summary.schemas[c.schema_id].data.decode())
                for c in summary.channels.values()}
    advertised = {c["topic"]: (c["encoding"], c["schemaName"], c["schema"])
                  for c in client.channels.values()}
    assert advertised == recorded
    # The server's clock follows the run's log time.
    assert client.times and client.times == sorted(client.times)
    assert logged[0][1] <= client.times[0] and client.times[-1] <= logged[-1][1]


def test_a_full_queue_drops_the_oldest_for_the_viewer_never_blocks():
    live = LiveView(port=0, capacity=3)  # not started: nothing drains it
    for k in range(5):
        live.offer("/ema/state", k, b"{}")
    assert live.dropped == 2
    assert [t for _, t, _ in live._queue] == [2, 3, 4]  # the newest kept


def test_listens_on_loopback_by_default_and_refuses_a_bad_port():
    live = LiveView(port=0).start()
    try:
        assert live.url == f"ws://127.0.0.1:{live.port}" and live.port != 0
    finally:
        live.stop()
    with pytest.raises(ValueError, match="port"):
        LiveView(port=70000)


def test_run_live_refuses_a_taken_port_before_any_device(tmp_path, capsys):
    plan = tmp_path / "one.toml"
    plan.write_text(ONE_CASE)
    live = LiveView(port=0).start()
    try:
        code = main(["run", str(plan), "--live", "--port", str(live.port),
                     "--out", str(tmp_path / "logs")])
    finally:
        live.stop()
    err = capsys.readouterr().err
    assert code == 3
    assert f"--live: cannot listen on 127.0.0.1:{live.port}" in err
    assert not (tmp_path / "logs").exists()  # no run, no log
