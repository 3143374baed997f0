"""Concentration profiles on packings of known solid fraction (spheres and two-sphere clumps)."""

import numpy as np
import pytest

from postprocess.clump_overlap import overlap_template
from postprocess.concentration import SolidVolume
from postprocess.geometry import ChannelGeometry
from postprocess.runfile import RunFile


def _open(path):
    run = RunFile(path)
    return run, ChannelGeometry.from_run(run)


@pytest.fixture(scope="module")
def cubic_run(tmp_path_factory, syn):
    """Simple cubic packing of 40 mm spheres, 20 x 20 x 20, in a 0.8 m block."""
    d = 0.04
    c = syn.simple_cubic(d, 20, 20, 20)
    n = len(c)
    scene = syn.scene_toml([0, 0, 0], [4, 0.8, 1], [0, 0, 0], [0.8, 0.8, 0.8], 0.8, [d])
    path = tmp_path_factory.mktemp("cubic") / "particles.h5"
    frames = [(0.0, c, np.zeros((n, 3)), syn.identity(n))]
    return syn.write_run(path, np.full(n, d), frames, scene=scene)


def test_simple_cubic_column_gives_pi_over_6(cubic_run):
    run, g = _open(cubic_run)
    with run:
        sv = SolidVolume(run, g)
        prof = sv.column_profile(run.frame(0), 0.4, z_top=0.8)
        # scaled column 0.24 m x 0.48 m: it cuts spheres at its x sides (0.28, 0.52 m)
        assert prof.x_range == pytest.approx((0.28, 0.52))
        assert prof.y_range == pytest.approx((0.16, 0.64))
        assert prof.z.size == 200  # 0.01 m scaled by 0.4: 4 mm bins
        assert prof.mean() == pytest.approx(np.pi / 6, rel=1e-3)
        # within one layer the profile is the slab area fraction pi (r^2 - dz^2) / d^2
        z = prof.z[:10]
        expect = np.pi * (0.02**2 - (z - 0.02) ** 2) / 0.04**2
        assert np.allclose(prof.concentration[:10], expect, rtol=2e-2)


def test_moving_layer_porosity_of_cubic_block(cubic_run):
    run, g = _open(cubic_run)
    with run:
        sv = SolidVolume(run, g)
        x_edges = np.arange(0.0, 0.8001, 0.04)
        surface = np.full(x_edges.size - 1, 0.8)  # flat top of the block
        phi, n = sv.moving_layer_porosity(run.frame(0), x_edges, surface)
        assert n == 20
        assert phi == pytest.approx(1 - np.pi / 6, rel=1e-9)  # 3 whole layers of 40 mm


def test_overlap_template_weights_sum_to_the_excess(syn):
    off, rad = syn.two_sphere_template(0.2)
    pts, w = overlap_template(off, rad, 20)
    excess = np.sum(4 / 3 * np.pi * rad**3) - np.pi / 6
    assert w.sum() == pytest.approx(excess, rel=1e-12)
    assert np.all(np.abs(pts[:, 0]) <= rad[0] - 0.2 + 1e-12)  # inside the lens only


def test_clump_lattice_concentration_counts_overlaps_once(tmp_path, syn):
    rng = np.random.default_rng(3)
    off, rad = syn.two_sphere_template(0.2)
    a, d = 0.08, 0.05  # one randomly turned clump per 80 mm cell
    c = syn.simple_cubic(a, 10, 10, 10)
    n = len(c)
    scene = syn.scene_toml([0, 0, 0], [4, 0.8, 0.8], [0, 0, 0], [0.8, 0.8, 0.8], 0.8, [d])
    q = syn.random_quaternions(rng, n)
    path = syn.write_run(
        tmp_path / "p.h5",
        np.full(n, d),
        [(0.0, c, np.zeros((n, 3)), q)],
        shapes={"duo": (off, rad)},
        scene=scene,
    )
    run, g = _open(path)
    with run:
        sv = SolidVolume(run, g)
        ze = np.arange(0.0, 0.8001, 0.01)
        conc = sv.concentration(run.frame(0), np.array([0.0, 0.8]), (0.0, 0.8), ze)[0]
        expect = np.pi / 6 * d**3 / a**3
        assert conc.mean() == pytest.approx(expect, rel=1e-10)
        # layer by layer (80 mm = 8 bins per layer of clumps) within 1 %
        layers = conc.reshape(10, 8).mean(axis=1)
        assert np.allclose(layers, expect, rtol=1e-2)
        sum_of_spheres = np.sum(4 / 3 * np.pi * rad**3) / (np.pi / 6)
        assert sum_of_spheres > 1.1  # the member spheres alone would overcount by > 10 %
