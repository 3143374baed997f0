"""Runs to rest (:mod:`dem.rest`, ``time.until_rest``): the rest criterion on known motions, a
run that stops once its deposit is at rest, and the refusals of bad settings (the coupled run
that stops at rest is in tests/coupling/test_coupled_rest.py)."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from coupling.runs.cli import main
from coupling.scene.toml_write import dumps_toml
from dem.output import read_particle_file
from dem.rest import RestWatch, kinetic_energy, rest_speed, rest_threshold, volume_mean_diameter


def test_rest_speed_and_threshold_by_hand():
    assert rest_speed(0.07, 9.81) == pytest.approx(0.01 * math.sqrt(9.81 * 0.07))
    v, e = rest_threshold(np.array([1.0, 3.0]), 0.07, 9.81)
    assert e == pytest.approx(0.5 * 4.0 * v * v)
    # volume weights d^3: (1 * 1 + 8 * 2) / 9
    assert volume_mean_diameter([1.0, 2.0]) == pytest.approx(17.0 / 9.0)
    vel = np.array([[1.0, 0, 0], [np.nan, 0, 0], [0, 2.0, 0]])
    assert kinetic_energy(np.array([2.0, 5.0, 1.0]), vel) == pytest.approx(1.0 + 2.0)


def test_the_watch_needs_the_hold_after_the_gate_and_restarts_on_motion():
    mass, d = np.ones(10), np.full(10, 0.05)
    w = RestWatch(mass, d, 9.81, t_start=0.2, hold=0.3)
    slow = np.full((10, 3), 0.1 * w.v_rest)
    fast = np.full((10, 3), 2.0 * w.v_rest)
    assert not w.update(0.1, slow), "at rest before the gate opened"
    assert w.quiet_since is None
    for t in (0.3, 0.4, 0.5):
        assert not w.update(t, slow)
    assert w.update(0.6, slow) and w.quiet_since == pytest.approx(0.3)
    assert not w.update(0.7, fast) and w.quiet_since is None
    # removed bodies (NaN) neither move nor weigh
    slow[:5] = np.nan
    assert not w.update(0.8, slow) and w.quiet_since == pytest.approx(0.8)


DROP = {
    "name": "drop",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.3, 0.2, 0.3]},
    "material": {"youngs_modulus": 5e6, "restitution": 0.2},
    "walls": [{"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}],
    "particles": {
        "source": "explicit",
        "bodies": [{"position": [0.1, 0.1, 0.06], "diameter": 0.04}],
    },
    "time": {"end": 2.0, "output_interval": 0.02, "until_rest": True, "rest_hold": 0.1},
    "run": {"checkpoint_interval": 0.5},
}


def test_a_run_until_rest_stops_once_the_deposit_is_at_rest(tmp_path, capsys):
    scene = tmp_path / "drop.toml"
    scene.write_text(dumps_toml(DROP))
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "at rest since" in err
    run = read_particle_file(out / "particles.h5")
    marker = json.loads((out / "gravelfoam-run.json").read_text())
    since, stop = marker["at_rest"]["at_rest_since"], marker["at_rest"]["stopped_at"]
    assert run.time[-1] == pytest.approx(stop)
    assert stop < 1.0, "a 2 cm drop rests within a second"
    assert stop - since == pytest.approx(0.1, abs=0.021)
    mass = run.mass
    v_rest, e_rest = rest_threshold(mass, 0.04, 9.81)
    ke = [kinetic_energy(mass, run.velocity[k]) for k in range(run.time.size)]
    quiet = np.array(ke) < e_rest
    k_since = int(np.argmin(np.abs(run.time - since)))
    assert quiet[k_since:].all() and not quiet[k_since - 1]


def test_bad_rest_settings_are_refused(tmp_path, capsys):
    data = copy.deepcopy(DROP)
    data["time"]["rest_hold"] = 0.01
    scene = tmp_path / "bad.toml"
    scene.write_text(dumps_toml(data))
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "time.rest_hold = 0.01" in err and "0.02" in err
    assert not out.exists()
