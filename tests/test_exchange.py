"""Tests of the file-based DEM <-> fluid exchange protocol (coupling.foam.exchange).

Fake peers are small Python subprocesses, so no OpenFOAM is needed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import coupling.foam.exchange as exchange
from coupling.foam.errors import (
    ExchangeFormatError,
    ExchangeOutOfOrder,
    ExchangePeerDied,
    ExchangeTimeout,
)
from coupling.foam.exchange import (
    DATA_FILE,
    ExchangeChannel,
    dem_endpoints,
    exchange_dir_for_case,
    fluid_endpoints,
    step_header_name,
    to_dem_channel,
    to_fluid_channel,
)

ROOT = Path(__file__).resolve().parents[1]


class PopenPeer:
    """A subprocess with a log file, offering the Peer interface (poll, log_tail)."""

    def __init__(self, code: str, log: Path):
        self.log = log
        with open(log, "wb") as fh:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", textwrap.dedent(code)],
                stdout=fh,
                stderr=subprocess.STDOUT,
                cwd=ROOT,
                env={**os.environ, "PYTHONPATH": str(ROOT)},
            )

    def poll(self) -> int | None:
        return self.proc.poll()

    def log_tail(self, n: int = 30) -> str:
        return "\n".join(self.log.read_text().splitlines()[-n:])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def _to_fluid_fields(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "alphaSolid": rng.random(n) * 0.6,
        "Us": rng.normal(size=(n, 3)),
        "Ksl": rng.random(n) * 1e4,
    }


def _to_dem_fields(n: int, seed: int = 1) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "U": rng.normal(size=(n, 3)),
        "p": 1000 * 9.81 * rng.random(n),
        "gradp": rng.normal(size=(n, 3)),
        "alpha.water": rng.random(n),
    }


def test_round_trip_to_fluid_and_files_on_disk(tmp_path):
    ch = to_fluid_channel(tmp_path, 50)
    fields = _to_fluid_fields(50)
    ch.write_step(3, 0.3, fields, end_time=0.4)
    header_path = tmp_path / "to_fluid" / "step.00000003.json"
    obj = json.loads(header_path.read_text())
    assert obj == {
        "step": 3,
        "time": 0.3,
        "end_time": 0.4,
        "n_cells": 50,
        "fields": {"alphaSolid": [50], "Us": [50, 3], "Ksl": [50]},
        "command": "advance",
    }
    # one data file, the fields in the header's (the channel's) order
    raw = np.frombuffer((tmp_path / "to_fluid" / DATA_FILE).read_bytes(), "<f8")
    assert raw.size == 50 * 5
    np.testing.assert_array_equal(raw[:50], fields["alphaSolid"])
    np.testing.assert_array_equal(raw[50:200].reshape(50, 3), fields["Us"])
    np.testing.assert_array_equal(raw[200:], fields["Ksl"])
    header, got = ch.read_step(3, timeout=1.0)
    assert (header.step, header.time, header.end_time, header.command) == (3, 0.3, 0.4, "advance")
    for name, values in fields.items():
        np.testing.assert_array_equal(got[name], values)
    # the header is gone (the receipt); the data file stays for the next message
    assert sorted(p.name for p in (tmp_path / "to_fluid").iterdir()) == [DATA_FILE, "wake.fifo"]
    with pytest.raises(ExchangeTimeout):
        ch.read_step(3, timeout=0.05)


def test_round_trip_to_dem_with_optional_force_density(tmp_path):
    fluid = fluid_endpoints(tmp_path, 20)
    dem = dem_endpoints(tmp_path, 20)
    fields = _to_dem_fields(20)
    fields["forceDensity"] = np.full((20, 3), -9810.0)
    fluid.outgoing.write_step(0, 0.0, fields)
    assert (tmp_path / "to_dem" / DATA_FILE).stat().st_size == 20 * 11 * 8
    header, got = dem.incoming.read_step(0, timeout=1.0)
    assert header.end_time is None and "end_time" not in header.to_json()
    assert set(got) == {"U", "p", "gradp", "alpha.water", "forceDensity"}
    np.testing.assert_array_equal(got["forceDensity"], -9810.0)
    np.testing.assert_array_equal(got["p"], fields["p"])


def test_stop_message_needs_no_fields(tmp_path):
    dem = dem_endpoints(tmp_path, 10)
    dem.outgoing.write_step(7, 0.7, {}, command="stop")
    fluid = fluid_endpoints(tmp_path, 10)
    header, got = fluid.incoming.read_step(7, timeout=1.0)
    assert header.command == "stop" and got == {}


def test_write_validation(tmp_path):
    ch = to_fluid_channel(tmp_path, 10)
    fields = _to_fluid_fields(10)
    with pytest.raises(ExchangeFormatError, match="shape"):
        ch.write_step(0, 0.0, {**fields, "Us": np.zeros((10, 2))}, end_time=0.1)
    with pytest.raises(ExchangeFormatError, match="missing fields"):
        ch.write_step(0, 0.0, {"alphaSolid": fields["alphaSolid"]}, end_time=0.1)
    with pytest.raises(ExchangeFormatError, match="unknown field"):
        ch.write_step(0, 0.0, {**fields, "bogus": np.zeros(10)}, end_time=0.1)
    with pytest.raises(ExchangeFormatError, match="invalid exchange field name"):
        ch.write_step(0, 0.0, {**fields, "../x": np.zeros(10)}, end_time=0.1)
    with pytest.raises(ValueError, match="end_time"):
        ch.write_step(0, 0.0, fields)
    with pytest.raises(ValueError, match="end_time"):
        ch.write_step(0, 0.2, fields, end_time=0.1)
    with pytest.raises(ValueError, match="no end_time"):
        to_dem_channel(tmp_path, 10).write_step(0, 0.0, _to_dem_fields(10), end_time=0.1)
    with pytest.raises(ValueError, match="command"):
        ch.write_step(0, 0.0, fields, end_time=0.1, command="pause")
    assert ch.pending_steps() == []


def test_missing_step_times_out(tmp_path):
    ch = to_dem_channel(tmp_path, 10)
    t0 = time.monotonic()
    with pytest.raises(ExchangeTimeout, match="no step 4"):
        ch.read_step(4, timeout=0.3)
    elapsed = time.monotonic() - t0
    # waited the whole timeout, and then gave up (a loaded machine may add seconds, so the
    # upper bound only rules out waiting on; the poll schedule's own bound is tested below)
    assert 0.3 <= elapsed < 10.0


def test_later_step_while_expected_missing_is_out_of_order(tmp_path):
    ch = to_fluid_channel(tmp_path, 10)
    ch.write_step(5, 0.5, _to_fluid_fields(10), end_time=0.6)
    with pytest.raises(ExchangeOutOfOrder) as info:
        ch.read_step(4, timeout=1.0)
    assert (info.value.expected, info.value.found) == (4, 5)
    assert "expected step 4, found step 5" in str(info.value)


def test_header_with_wrong_step_number_is_out_of_order(tmp_path):
    ch = to_fluid_channel(tmp_path, 10)
    ch.write_step(2, 0.2, _to_fluid_fields(10), end_time=0.3)
    folder = tmp_path / "to_fluid"
    obj = json.loads((folder / step_header_name(2)).read_text())
    obj["step"] = 9
    (folder / step_header_name(2)).write_text(json.dumps(obj))
    with pytest.raises(ExchangeOutOfOrder, match="expected step 2, found step 9"):
        ch.read_step(2, timeout=1.0)


def test_size_mismatches_are_reported(tmp_path):
    ch = to_fluid_channel(tmp_path, 10)
    ch.write_step(0, 0.0, _to_fluid_fields(10), end_time=0.1)
    folder = tmp_path / "to_fluid"
    data = folder / DATA_FILE
    data.write_bytes(data.read_bytes()[:-8])
    with pytest.raises(ExchangeFormatError, match="392 bytes, expected 400"):
        ch.read_step(0, timeout=1.0)
    other = to_fluid_channel(tmp_path / "b", 11)
    to_fluid_channel(tmp_path / "b", 10).write_step(0, 0.0, _to_fluid_fields(10), end_time=0.1)
    with pytest.raises(ExchangeFormatError, match="n_cells 10 differs"):
        other.read_step(0, timeout=1.0)


def test_writing_ahead_of_the_reader_is_refused(tmp_path):
    """The data file is rewritten in place: a second message before the first is read
    would overwrite it, so the writer refuses while one of its headers is unread."""
    ch = to_fluid_channel(tmp_path, 10)
    first = _to_fluid_fields(10, seed=1)
    ch.write_step(0, 0.0, first, end_time=0.1)
    with pytest.raises(ExchangeFormatError, match="step 0 .* is still unread"):
        ch.write_step(1, 0.1, _to_fluid_fields(10, seed=2), end_time=0.2)
    _, got = ch.read_step(0, timeout=1.0)
    np.testing.assert_array_equal(got["Us"], first["Us"])  # untouched by the refused write
    second = _to_fluid_fields(10, seed=2)
    ch.write_step(1, 0.1, second, end_time=0.2)
    _, got = ch.read_step(1, timeout=1.0)
    np.testing.assert_array_equal(got["Ksl"], second["Ksl"])
    # a shorter message (stop: no fields) leaves the data file alone
    ch.write_step(2, 0.2, {}, command="stop")
    header, got = ch.read_step(2, timeout=1.0)
    assert header.command == "stop" and got == {}


def test_header_is_renamed_last_and_nothing_partial_is_visible(tmp_path, monkeypatch):
    renamed: list[tuple[str, set[str]]] = []
    real_replace = os.replace

    def recording_replace(src, dst):
        real_replace(src, dst)
        visible = {p.name for p in Path(dst).parent.iterdir()}
        renamed.append((Path(dst).name, visible))

    monkeypatch.setattr(exchange.os, "replace", recording_replace)
    to_fluid_channel(tmp_path, 10).write_step(1, 0.1, _to_fluid_fields(10), end_time=0.2)
    names = [name for name, _ in renamed]
    assert names == ["step.00000001.json"]  # the data is written in place before it
    assert DATA_FILE in renamed[-1][1]
    assert not any(n.endswith(".tmp") for n in renamed[-1][1])


def test_concurrent_writer_never_shows_partial_messages(tmp_path):
    n_cells, n_steps = 200_000, 12
    peer = PopenPeer(
        f"""
        import time
        import numpy as np
        from coupling.foam.exchange import to_dem_channel
        ch = to_dem_channel({str(tmp_path)!r}, {n_cells})
        for step in range({n_steps}):
            while ch.pending_steps():  # the protocol alternates: wait for the receipt
                time.sleep(1e-4)
            v = float(step)
            ch.write_step(step, 0.1 * step, {{
                "U": np.full(({n_cells}, 3), v), "p": np.full({n_cells}, v),
                "gradp": np.full(({n_cells}, 3), -v), "alpha.water": np.full({n_cells}, v)}})
        """,
        tmp_path / "log.writer",
    )
    try:
        ch = to_dem_channel(tmp_path, n_cells)
        for step in range(n_steps):
            header, fields = ch.read_step(step, timeout=30.0, peer=peer)
            assert header.time == pytest.approx(0.1 * step)
            for name, values in fields.items():
                expected = -float(step) if name == "gradp" else float(step)
                assert values.min() == values.max() == expected, (step, name)
        assert peer.proc.wait(timeout=30) == 0
    finally:
        peer.close()


def test_peer_that_exits_is_detected_with_log_tail(tmp_path):
    peer = PopenPeer(
        """
        import sys, time
        print("fake solver: reading couplingProperties", flush=True)
        time.sleep(0.3)
        print("--> FOAM FATAL ERROR: cannot open exchangeDir", flush=True)
        sys.exit(3)
        """,
        tmp_path / "log.fake",
    )
    try:
        ch = to_dem_channel(tmp_path, 10)
        t0 = time.monotonic()
        with pytest.raises(ExchangePeerDied) as info:
            ch.read_step(0, timeout=120.0, peer=peer)
        assert time.monotonic() - t0 < 60.0  # seen by the peer check, not by the timeout
        assert info.value.returncode == 3
        assert "FOAM FATAL ERROR: cannot open exchangeDir" in str(info.value)
        assert "waited for step 0" in str(info.value)
    finally:
        peer.close()


def test_killed_peer_is_detected_within_timeout(tmp_path):
    peer = PopenPeer("import time\nprint('solver running', flush=True)\ntime.sleep(60)\n",
                     tmp_path / "log.fake")  # fmt: skip
    try:
        # kill it once it runs (its line is in the log); a fixed 0.2 s sleep raced with a
        # slow interpreter start on a loaded machine
        deadline = time.monotonic() + 60.0
        while "solver running" not in peer.log_tail() and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(peer.proc.pid, signal.SIGKILL)
        ch = to_dem_channel(tmp_path, 10)
        t0 = time.monotonic()
        with pytest.raises(ExchangePeerDied) as info:
            ch.read_step(1, timeout=120.0, peer=peer)
        assert time.monotonic() - t0 < 60.0  # seen by the peer check, not by the timeout
        assert info.value.returncode == -signal.SIGKILL
        assert "solver running" in info.value.log_tail
    finally:
        peer.close()


def test_message_written_just_before_peer_exit_is_still_read(tmp_path):
    peer = PopenPeer(
        f"""
        import numpy as np
        from coupling.foam.exchange import to_dem_channel
        ch = to_dem_channel({str(tmp_path)!r}, 5)
        ch.write_step(4, 0.4, {{"U": np.ones((5, 3)), "p": np.ones(5),
                               "gradp": np.ones((5, 3)), "alpha.water": np.ones(5)}})
        """,
        tmp_path / "log.fake",
    )
    try:
        peer.proc.wait(timeout=30)
        header, fields = to_dem_channel(tmp_path, 5).read_step(4, timeout=5.0, peer=peer)
        assert header.step == 4 and fields["p"].sum() == 5.0
    finally:
        peer.close()


def test_exchange_dir_resolution(tmp_path):
    assert exchange_dir_for_case(tmp_path) == tmp_path / "exchange"
    assert exchange_dir_for_case(tmp_path, "xch") == tmp_path / "xch"
    assert exchange_dir_for_case(tmp_path, "/dev/shm/x") == Path("/dev/shm/x")
    with pytest.raises(ValueError):
        exchange_dir_for_case(tmp_path, 'a";b')


def test_clear_removes_stale_messages(tmp_path):
    ch = ExchangeChannel(tmp_path / "f", 4, {"p": 1})
    ch.write_step(0, 0.0, {"p": np.zeros(4)})
    (tmp_path / "f" / "p.00000001.bin.tmp").write_bytes(b"x")
    assert ch.clear() == 3
    assert ch.pending_steps() == []


def test_cost_per_macro_step_100k_cells(tmp_path):
    """Write + read of both directions for 100,000 cells: bytes exact; the time is printed
    (a benchmark figure, not asserted: it depends on the machine and its load)."""
    n = 100_000
    dem = dem_endpoints(tmp_path, n)
    fluid = fluid_endpoints(tmp_path, n)
    f_in, f_out = _to_fluid_fields(n), _to_dem_fields(n)
    dem.outgoing.write_step(0, 0.0, f_in, end_time=0.01)  # warm-up
    fluid.incoming.read_step(0, 1.0)
    times = []
    for step in range(1, 6):
        t0 = time.perf_counter()
        dem.outgoing.write_step(step, 0.01 * step, f_in, end_time=0.01 * (step + 1))
        bytes_fluid = sum(p.stat().st_size for p in (tmp_path / "to_fluid").iterdir())
        fluid.incoming.read_step(step, 1.0)
        fluid.outgoing.write_step(step + 1, 0.01 * (step + 1), f_out)
        bytes_dem = sum(p.stat().st_size for p in (tmp_path / "to_dem").iterdir())
        dem.incoming.read_step(step + 1, 1.0)
        times.append(time.perf_counter() - t0)
    assert n * 5 * 8 <= bytes_fluid < n * 5 * 8 + 512
    assert n * 8 * 8 <= bytes_dem < n * 8 * 8 + 512
    best = min(times)
    print(f"\nexchange 100k cells: {best * 1e3:.1f} ms per macro step (both directions), "
          f"{bytes_fluid} B to_fluid + {bytes_dem} B to_dem")  # fmt: skip


def test_poll_interval_keeps_the_oversleep_within_a_tenth_of_the_wait():
    from coupling.foam.exchange import POLL_FIRST_S, POLL_MAX_S, poll_interval

    # a message landing at any time T is seen by T + poll_interval(T) at the latest
    for waited in (0.0, 1e-4, 5e-3, 0.02, 0.1, 0.3, 10.0):
        dt = poll_interval(waited)
        assert POLL_FIRST_S <= dt <= POLL_MAX_S
        assert dt <= max(POLL_FIRST_S, 0.1 * waited) + 1e-15
    # the schedule it gives for a 20 ms wait: about 20 polls, the last under 2 ms late
    t, n = 0.0, 0
    while t < 0.02:
        t += poll_interval(t)
        n += 1
    assert t - 0.02 <= 0.1 * 0.02 + POLL_FIRST_S and 10 <= n <= 25


def _latency_of_a_late_message(ch, writer, delay, step):
    """Seconds from the start of a write ``delay`` s after the reader began to the read."""
    import threading

    started = {}

    def write():
        time.sleep(delay)
        started["t"] = time.monotonic()
        writer(step)

    thread = threading.Thread(target=write)
    thread.start()
    ch.read_step(step, timeout=10.0)
    done = time.monotonic()
    thread.join()
    return done - started["t"]


def test_wake_pipe_lets_the_reader_see_a_message_at_once(tmp_path, monkeypatch):
    """A message landing after 0.2 s of waiting is seen through the pipe at once, and
    without the pipe still seen.

    The polling fallback is slowed to one look per 5 s here, so that a latency far below
    5 s can only come from the pipe: the check does not hang on the machine's scheduling
    latency (a median of 2.9 ms on a loaded 2-core machine, over the old 2 ms bound)."""
    n = 10
    out = to_fluid_channel(tmp_path, n)
    ch = to_fluid_channel(tmp_path, n)
    assert ch.wake.fd is not None and (tmp_path / "to_fluid" / "wake.fifo").is_fifo()
    fields = _to_fluid_fields(n)

    def writer(step):
        out.write_step(step, 0.1 * step, fields, end_time=0.1 * step + 0.1)

    monkeypatch.setattr(exchange, "poll_interval", lambda waited: 5.0)
    lat = [_latency_of_a_late_message(ch, writer, 0.2, k) for k in range(5)]
    print(f"\nwake-pipe latency: median {np.median(lat) * 1e3:.2f} ms")
    assert np.median(lat) < 1.0, lat

    # stale wakes (a message read without waiting) do not make a later wait return early
    writer(5)
    ch.read_step(5, timeout=1.0)
    t0 = time.monotonic()
    with pytest.raises(ExchangeTimeout):
        ch.read_step(6, timeout=0.3)
    assert time.monotonic() - t0 >= 0.3
    monkeypatch.undo()

    # no pipe (the name taken by a plain file): the reader falls back to polling
    other = tmp_path / "plain"
    (other / "to_fluid").mkdir(parents=True)
    (other / "to_fluid" / "wake.fifo").write_text("not a pipe")
    plain = to_fluid_channel(other, n)
    assert plain.wake.fd is None
    plain_out = to_fluid_channel(other, n)

    def plain_writer(step):
        plain_out.write_step(step, 0.0, fields, end_time=0.1)

    late = _latency_of_a_late_message(plain, plain_writer, 0.2, 0)
    # seen by a poll (within 0.1 * 0.2 s by the schedule, which the test above checks),
    # long before the 10 s timeout: the bound leaves room for a loaded machine
    assert late < 5.0, late

    # the end of a run removes the pipes and the data files: the folders are left empty
    ends = dem_endpoints(tmp_path / "run", n)
    pipes = [tmp_path / "run" / side / "wake.fifo" for side in ("to_fluid", "to_dem")]
    assert all(p.is_fifo() for p in pipes)
    ends.outgoing.write_step(0, 0.0, fields, end_time=0.1)
    fluid_endpoints(tmp_path / "run", n).incoming.read_step(0, timeout=1.0)
    ends.close(remove=True)
    assert not list((tmp_path / "run" / "to_fluid").iterdir())
    assert not list((tmp_path / "run" / "to_dem").iterdir())
