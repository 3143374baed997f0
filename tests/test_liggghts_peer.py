"""Tests of the LIGGGHTS 3.8 benchmark peer (``bench/liggghts_peer.py``).

The parsing, lattice and pose-fitting tests need only numpy. The smoke tests run the installed
LIGGGHTS on a handful of spheres and are skipped, with the reason, when no LIGGGHTS executable is
on ``PATH``.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

_PEER_PATH = Path(__file__).resolve().parents[1] / "bench" / "liggghts_peer.py"
_spec = importlib.util.spec_from_file_location("liggghts_peer", _PEER_PATH)
peer = importlib.util.module_from_spec(_spec)
sys.modules["liggghts_peer"] = peer
_spec.loader.exec_module(peer)

needs_liggghts = pytest.mark.skipif(
    not peer.liggghts_available(),
    reason="LIGGGHTS not installed (no liggghts/lmp_* executable answering -h on PATH)",
)

_SAMPLE_LOG = """\
Setting up run at Sat Dec 12 20:10:54 2026
    Step    Atoms         KinEng            CPU
       0      960              0              0
    2000      960  0.00014221447    0.075808029
Loop time of 0.5 on 2 procs for 2000 steps with 1000 atoms, finish time Sat Dec 12 20:10:54 2026


Pair  time (%) = 0.3 (60.0)
Neigh time (%) = 0.05 (10.0)
Comm  time (%) = 0.05 (10.0)
Outpt time (%) = 0.0 (0.0)
Other time (%) = 0.1 (20.0)

Nlocal:    500 ave 500 max 500 min
Histogram: 2 0 0 0 0 0 0 0 0 0

Total # of neighbors = 4200
Ave neighs/atom = 4.2
Neighbor list builds = 7
Dangerous builds = 0
"""


def test_parse_loop_timing_reads_last_block():
    two_runs = _SAMPLE_LOG.replace("0.5 on 2", "9.0 on 2").replace("(60.0)", "(1.0)") + _SAMPLE_LOG
    timing = peer.parse_loop_timing(two_runs)
    assert timing["wall_s"] == 0.5
    assert timing["ranks"] == 2
    assert timing["n_steps"] == 2000
    assert timing["n_particles"] == 1000
    # 1e9 * 0.5 s / (2000 steps * 1000 atoms) = 250 ns
    assert timing["ns_per_particle_step"] == pytest.approx(250.0)
    assert timing["pair_time_fraction"] == pytest.approx(0.6)
    assert sum(timing["breakdown"].values()) == pytest.approx(1.0)
    assert timing["rebuilds"] == 7


def test_combine_loop_timings_sums_blocks_and_keeps_the_best():
    slow = _SAMPLE_LOG.replace("0.5 on 2", "1.5 on 2").replace("(60.0)", "(80.0)")
    slow = slow.replace("(20.0)", "(0.0)")
    blocks = peer.parse_loop_timings(_SAMPLE_LOG + slow)
    assert [b["wall_s"] for b in blocks] == [0.5, 1.5]
    total = peer.combine_loop_timings(blocks)
    assert total["wall_s"] == pytest.approx(2.0)
    assert total["n_steps"] == 4000
    # 1e9 * 2 s / (4000 * 1000) = 500 ns; best block 250 ns, slow block 750 ns
    assert total["ns_per_particle_step"] == pytest.approx(500.0)
    assert total["best_ns_per_particle_step"] == pytest.approx(250.0)
    assert total["block_ns_per_particle_step"] == pytest.approx([250.0, 750.0])
    # time-weighted pair share: (0.5 * 0.6 + 1.5 * 0.8) / 2 = 0.75
    assert total["pair_time_fraction"] == pytest.approx(0.75)
    assert total["rebuilds"] == 14
    no_builds = _SAMPLE_LOG.replace("Neighbor list builds = 7\n", "")
    assert peer.parse_loop_timing(no_builds)["rebuilds"] is None


def test_parse_loop_timing_without_loop_line_raises():
    with pytest.raises(peer.LiggghtsError, match="Loop time"):
        peer.parse_loop_timing("ERROR: something\n")


def test_rayleigh_time_closed_form():
    params = peer.GranularParameters()
    shear = 5e6 / 2.6
    expected = math.pi * 1e-3 * math.sqrt(2500.0 / shear) / (0.1631 * 0.3 + 0.8766)
    assert params.rayleigh_time(2e-3) == pytest.approx(expected, rel=1e-12)
    # dt = 1e-5 s is about 8 % of it for the benchmark spheres
    assert 0.05 < 1e-5 / expected < 0.1


@pytest.mark.parametrize(
    "field,value", [("poisson_ratio", 0.5), ("restitution", 0.0), ("density", float("nan"))]
)
def test_parameters_reject_bad_values(field, value):
    kwargs = {field: value}
    with pytest.raises(ValueError, match=field):
        peer.GranularParameters(**kwargs).validate()


def test_jittered_lattice_has_no_overlap_and_fits_the_box():
    d = 2e-3
    pos, top = peer.jittered_lattice(500, d, 10 * d, spacing=1.1 * d, jitter=0.04 * d, seed=3)
    assert pos.shape == (500, 3)
    gaps = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2) + np.eye(500)
    assert gaps.min() >= d * (1.1 - 0.08) - 1e-15
    assert pos[:, :2].min() >= 0.5 * d and pos[:, :2].max() <= 9.5 * d
    assert top == pytest.approx(pos[:, 2].max() + 0.5 * d)
    again, _ = peer.jittered_lattice(500, d, 10 * d, spacing=1.1 * d, jitter=0.04 * d, seed=3)
    np.testing.assert_array_equal(pos, again)


def test_fit_rigid_poses_recovers_a_known_rotation():
    offsets = peer.tetrahedral_clump_offsets(2e-3)
    half = 0.5 * 1.1
    quat = np.array([math.cos(half), math.sin(half) * 0.6, 0.0, math.sin(half) * 0.8])
    w, x, y, z = quat
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    origin = np.array([0.01, 0.02, 0.03])
    members = origin + offsets @ rot.T
    origins, quats, residual = peer.fit_rigid_poses(np.vstack([members, members]), offsets)
    assert residual < 1e-15
    np.testing.assert_allclose(origins[1], origin, atol=1e-15)
    # Shepperd's conversion keeps the zero component to a few ulps (one square root per
    # component left ~1e-8 there, machine-dependent); 1e-10 is far above round-off
    np.testing.assert_allclose(quats[0] * np.sign(quats[0, 0]), quat, atol=1e-10)


def test_command_is_a_list_with_mpi_for_two_ranks():
    if peer.find_liggghts() is None or peer.find_mpi_launcher() is None:
        pytest.skip("LIGGGHTS or mpirun not installed")
    cmd = peer._command(2, "in.liggghts")
    assert Path(cmd[0]) == peer.find_mpi_launcher()
    assert cmd[cmd.index("-np") + 1] == "2"
    assert cmd[cmd.index("-in") + 1] == "in.liggghts"
    assert cmd[cmd.index("-log") + 1] == peer.LOG_NAME
    assert peer._command(1, "in.liggghts")[0] == str(peer.find_liggghts())
    assert ("--allow-run-as-root" in cmd) == peer._is_root()


@needs_liggghts
def test_liggghts_version_is_3_8():
    assert "3.8" in peer.liggghts_version()


@needs_liggghts
def test_failure_names_liggghts_and_quotes_the_log(tmp_path):
    with pytest.raises(peer.LiggghtsError, match="LIGGGHTS failed") as info:
        peer.run_liggghts("units si\nnot_a_command 1 2\n", tmp_path)
    assert "not_a_command" in str(info.value) or "Unknown command" in str(info.value)
    assert (tmp_path / peer.LOG_NAME).is_file()


@needs_liggghts
def test_single_sphere_rests_at_the_hertz_overlap(tmp_path):
    """One sphere settled on the floor sinks by the Hertz overlap of its weight.

    delta = (3 m g / (4 E* sqrt(R)))^(2/3) with E* = E / (2 (1 - nu^2)) (sphere and wall of
    the same material) checks that E, nu, density and gravity reach LIGGGHTS as meant.
    """
    d, rho, e_mod, nu = 2e-3, 2500.0, 5e6, 0.3
    bed = peer.make_settled_bed(tmp_path, n_spheres=1, box_width_d=2.0, n_ranks=1)
    z = peer.load_bed(bed)["positions"][0, 2]
    mass = rho * math.pi / 6 * d**3
    e_star = e_mod / (2 * (1 - nu**2))
    delta = (3 * mass * 9.81 / (4 * e_star * math.sqrt(0.5 * d))) ** (2 / 3)
    assert 0.5 * d - z == pytest.approx(delta, rel=1e-3)


@needs_liggghts
def test_small_bed_settles_is_cached_and_times(tmp_path):
    n = 200
    bed = peer.make_settled_bed(tmp_path, n_spheres=n, box_width_d=6.0, n_ranks=1)
    data = peer.load_bed(bed)
    pos, d = data["positions"], data["diameter"]
    assert pos.shape == (n, 3)
    assert (pos >= data["box_lo"] + 0.45 * d).all() and (pos <= data["box_hi"] - 0.45 * d).all()
    # settled: the solid fraction below the top layer is a dense random packing (0.5..0.66)
    height = np.quantile(pos[:, 2], 0.9)
    below = pos[:, 2] < height
    fraction = below.sum() * math.pi / 6 * d**3 / ((6 * d) ** 2 * height)
    assert 0.45 < fraction < 0.66
    assert peer.bed_parameters(bed) == peer.GranularParameters()
    mtime = bed.stat().st_mtime_ns
    assert peer.make_settled_bed(tmp_path, n_spheres=n, box_width_d=6.0, n_ranks=1) == bed
    assert bed.stat().st_mtime_ns == mtime
    result = peer.time_liggghts(bed, 200, 1, tmp_path / "time", n_blocks=2)
    assert result["n_particles"] == n and result["n_steps"] == 200 and result["ranks"] == 1
    assert len(result["block_ns_per_particle_step"]) == 2
    assert result["best_ns_per_particle_step"] <= result["ns_per_particle_step"]
    assert result["ns_per_particle_step"] == pytest.approx(
        1e9 * result["wall_s"] / (200 * n), rel=1e-9
    )
    assert 0.0 < result["pair_time_fraction"] < 1.0
    assert (tmp_path / "time" / peer.LOG_NAME).is_file()


def _small_collapse_bed(tmp_path):
    """A 4 x 2 x 2 column of 50-60 mm spheres in a 0.3 m periodic slice, floor and two x walls."""
    rng = np.random.default_rng(7)
    grid = np.stack(np.meshgrid(np.arange(4), np.arange(2), np.arange(2), indexing="ij"), -1)
    pos = 0.07 + 0.13 * grid.reshape(-1, 3).astype(float)
    pos[:, 1] = 0.075 + 0.15 * grid.reshape(-1, 3)[:, 1]
    diam = rng.uniform(0.05, 0.06, pos.shape[0])
    params = peer.GranularParameters(youngs_modulus=5e7, timestep=5e-5)
    planes = [(2, 0.0), (0, 0.0), (0, 1.0)]
    return peer.save_collapse_bed(
        tmp_path, pos, diam, (0.0, 0.0, 0.0), (1.0, 0.3, 0.6), planes, params, "test"
    )


def test_collapse_bed_refuses_y_slabs_narrower_than_the_contact_reach(tmp_path):
    bed = _small_collapse_bed(tmp_path)
    # 0.3 m / 5 ranks = 0.06 m < 0.06 m x 1.1 (diameter and skin): refused before LIGGGHTS runs
    with pytest.raises(ValueError, match="narrower than the contact reach"):
        peer.time_liggghts(bed, 10, 5, tmp_path / "time")
    assert not (tmp_path / "time" / "in.liggghts").exists()


@needs_liggghts
def test_collapse_bed_splits_the_slice_across_y_on_two_ranks(tmp_path):
    bed = _small_collapse_bed(tmp_path)
    result = peer.time_liggghts(bed, 100, 2, tmp_path / "time")
    assert result["n_particles"] == 16 and result["ranks"] == 2
    assert "processors 1 * 1" in (tmp_path / "time" / "in.liggghts").read_text()
    assert "1 by 2 by 1 MPI processor grid" in (tmp_path / "time" / peer.LOG_NAME).read_text()
    assert result["rebuilds"] is not None


@needs_liggghts
def test_small_clump_bed_settles_and_times(tmp_path):
    if not peer.liggghts_has_style("Fix styles", "multisphere"):
        pytest.skip("this LIGGGHTS build has no fix multisphere")
    n_clumps, d = 20, 2e-3
    bed = peer.make_settled_clump_bed(tmp_path, n_clumps=n_clumps, box_width_d=6.0, n_ranks=1)
    data = peer.load_bed(bed)
    pos, offsets = data["positions"], data["template_offsets"]
    assert pos.shape == (5 * n_clumps, 3)
    np.testing.assert_array_equal(data["body_index"], np.repeat(np.arange(n_clumps), 5))
    # every member keeps its template distance to the body's first (central) sphere
    members = pos.reshape(n_clumps, 5, 3)
    arms = np.linalg.norm(members - members[:, :1, :], axis=2)
    np.testing.assert_allclose(
        arms, np.broadcast_to(np.linalg.norm(offsets, axis=1), arms.shape), atol=1e-9
    )
    # resting: no member sinks into the floor by more than 1 % of its radius
    assert pos[:, 2].min() > 0.5 * d * 0.99
    assert bed.with_suffix(".restart").is_file()
    # union volume between the Bonferroni bounds S1 - S2 and S1 (S1: five sphere volumes,
    # S2: the 4 centre-outer lenses at distance R and the 6 outer-outer lenses at R sqrt(8/3))
    r = 0.5 * d
    lens = [math.pi * (4 * r + c) * (2 * r - c) ** 2 / (12 * c) for c in (r, r * math.sqrt(8 / 3))]
    s1, s2 = 5 * 4 / 3 * math.pi * r**3, 4 * lens[0] + 6 * lens[1]
    mass = float(data["liggghts_template_mass"])
    assert (s1 - s2) * 2500.0 < mass < s1 * 2500.0
    # tetrahedral symmetry: the three principal moments are equal (Monte Carlo noise < 1 %)
    inertia = data["liggghts_template_inertia"]
    assert np.ptp(inertia) < 0.01 * inertia.mean()
    result = peer.time_liggghts(bed, 100, 1, tmp_path / "time")
    assert result["kind"] == "clumps" and result["n_bodies"] == n_clumps
    assert result["n_particles"] == 5 * n_clumps and result["n_steps"] == 100


@needs_liggghts
def test_timeout_names_liggghts(tmp_path):
    script = "units si\nlabel again\njump SELF again\n"
    with pytest.raises(peer.LiggghtsError, match="LIGGGHTS ran past"):
        peer.run_liggghts(script, tmp_path, timeout_s=1.0)
