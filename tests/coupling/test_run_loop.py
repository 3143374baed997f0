"""The one time loop (:mod:`coupling.runs.loop`) and the DEM advance with fluid forces
(:mod:`coupling.runs.fluid_forces`): the order of the callbacks, a stop signal, a stop at rest,
the checkpoint schedule, and the chunks the fluids step in. Fakes stand in for the simulation,
so these run in milliseconds; the drivers' own tests pin the runs themselves."""

from __future__ import annotations

import pytest

from coupling.physics.quiescent import QuiescentFluid
from coupling.runs.fluid_forces import STEPS_PER_CHECK, NoFluid, advance_to
from coupling.runs.loop import CheckpointSchedule, TimeLoop


class Flag:
    def __init__(self):
        self.armed = False
        self.signum = None


class Stop(Exception):
    pass


def _loop(log, flag, signal_at=None, rest_at=None, finish=True):
    def advance(k):
        log.append(("advance", k, flag.armed))
        return k == signal_at

    def first(frame):
        log.append(("first", frame.index, frame.last))

    def second(frame):
        if frame.index == rest_at:
            frame.stop = True
        log.append(("second", frame.index))

    def on_signal(k):
        log.append(("signal", k))
        raise Stop

    def done():
        log.append(("finish", flag.armed))

    return TimeLoop(advance, [first, second], flag, on_signal, done if finish else None)


def test_frames_advance_then_call_the_callbacks_in_order_then_finish():
    log, flag = [], Flag()
    last = _loop(log, flag).run(2, 4)
    assert log == [
        ("advance", 2, True),
        ("first", 2, False),
        ("second", 2),
        ("advance", 3, True),
        ("first", 3, False),
        ("second", 3),
        ("advance", 4, True),
        ("first", 4, True),
        ("second", 4),
        ("finish", True),  # still armed: a signal there only sets the flag
    ]
    assert last.index == 4 and last.last and not flag.armed


def test_a_signal_skips_the_frame_and_finish_and_disarms():
    log, flag = [], Flag()
    with pytest.raises(Stop):
        _loop(log, flag, signal_at=3).run(1, 5)
    assert log[-2:] == [("advance", 3, True), ("signal", 3)]
    assert ("first", 3, False) not in log and not any(e[0] == "finish" for e in log)
    assert not flag.armed


def test_a_stop_ends_the_loop_after_that_frames_callbacks():
    log, flag = [], Flag()
    last = _loop(log, flag, rest_at=2).run(1, 5)
    assert log[-3:] == [("first", 2, False), ("second", 2), ("finish", True)]
    assert last.index == 2 and last.stop and not last.last


def test_no_frame_left_calls_only_finish():
    log, flag = [], Flag()
    assert _loop(log, flag).run(3, 2) is None
    assert log == [("finish", True)]


def test_checkpoints_fall_on_the_first_frame_at_or_past_each_multiple():
    s = CheckpointSchedule(0.04, 0.0)
    assert s.enabled and not s.due(0.02)
    assert s.due(0.04 - 1e-12)  # a frame time a rounding below the multiple counts
    s.taken(0.04 - 1e-12)
    assert not s.due(0.06) and s.due(0.1)
    s.taken(0.1)  # a late frame: the next multiple is 0.12, not 0.14
    assert not s.due(0.11) and s.due(0.12)
    resumed = CheckpointSchedule(0.04, 0.1)
    assert not resumed.due(0.1) and resumed.due(0.12)
    off = CheckpointSchedule(0.0, 0.0)
    assert not off.enabled and not off.due(1e6)
    off.taken(1.0)
    assert not off.due(1e6)


class FakeSim:
    def __init__(self, dt):
        self.time, self.dt, self.n_steps, self.chunks = 0.0, dt, 0, []

    def step(self, n):
        self.chunks.append(n)
        self.n_steps += n
        self.time = self.n_steps * self.dt


def test_dry_runs_step_in_chunks_to_the_output_time():
    sim, flag = FakeSim(1e-4), Flag()
    assert advance_to(sim, NoFluid(), 0.05, flag) is False
    assert sim.n_steps == 500 and max(sim.chunks) == STEPS_PER_CHECK
    assert advance_to(sim, NoFluid(), 0.05, flag) is False and sim.n_steps == 500


def test_a_signal_stops_the_advance_after_its_chunk():
    sim, flag = FakeSim(1e-4), Flag()
    flag.signum = 2
    assert advance_to(sim, NoFluid(every=7), 0.05, flag) is True
    assert sim.chunks == [7]


def test_quiescent_water_applies_its_loads_before_each_chunk():
    sim, flag = FakeSim(1e-3), Flag()
    fluid = QuiescentFluid(0.1, every=10)
    applied = []
    fluid.apply = lambda s: applied.append(s.n_steps)
    assert advance_to(sim, fluid, 0.034, flag) is False
    assert sim.chunks == [10, 10, 10, 4] and applied == [0, 10, 20, 30]
    assert fluid.steps_until(sim, 0.034) == 0
    # less than half a step left: done; more: at least one step
    assert fluid.steps_until(sim, sim.time + 0.4e-3) == 0
    assert fluid.steps_until(sim, sim.time + 0.6e-3) == 1
