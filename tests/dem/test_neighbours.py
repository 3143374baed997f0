"""Neighbour list against brute force, across the periodic boundary and after rebuilds,
and on every grid of 1 to 4 cells per axis (periodic y or not)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from dem.material import ContactMaterial
from dem.neighbours import VerletList, cell_offsets
from dem.shapes import make_template
from dem.simulation import Simulation
from dem.state import build_bodies, sphere_template

# the suite imports in importlib mode (test folders are not on sys.path): load the shared
# cloud helpers from their path
_spec = importlib.util.spec_from_file_location(
    "dem_neighbour_cases", Path(__file__).with_name("neighbour_cases.py")
)
cases = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cases)


def _listed_pairs(nl):
    rows = np.repeat(np.arange(nl.row_start.shape[0] - 1), np.diff(nl.row_start))
    return set(zip(rows.tolist(), nl.neighbours.tolist(), strict=True))


@pytest.mark.parametrize("periodic", [False, True])
def test_verlet_list_equals_brute_force(periodic):
    rng = np.random.default_rng(3)
    n = 600
    lo, hi = np.zeros(3), np.array([0.05, 0.03, 0.05])
    pos = rng.random((n, 3)) * hi
    radius = rng.uniform(0.001, 0.002, n)
    body = np.arange(n, dtype=np.int32)
    body[1::7] = body[0::7][: len(body[1::7])]  # some two-sphere bodies: no self contacts
    skin = 0.0005
    period = hi[1] if periodic else 0.0
    nl = VerletList(lo, hi, 2 * radius.max(), skin, period, 3)
    nl.build(pos, radius, body)
    expected = cases.brute_pairs(pos, radius, body, skin, period)
    assert _listed_pairs(nl) == expected
    if periodic:  # some pairs really cross the boundary
        assert any(abs(pos[i, 1] - pos[j, 1]) > hi[1] / 2 for i, j in expected)
    for row in range(n):  # rows are sorted
        seg = nl.neighbours[nl.row_start[row] : nl.row_start[row + 1]]
        assert np.all(np.diff(seg) > 0)


@pytest.mark.parametrize("divisions", [1, 2, 3])
@pytest.mark.parametrize("periodic", [False, True], ids=["walled_y", "periodic_y"])
def test_verlet_list_equals_brute_force_on_every_small_grid(periodic, divisions):
    """Every grid of 1 to 4 cut-off cells along x, y and z (64 grids), the list's cells those
    or 2 or 3 times finer (each sphere then scans as many cells each way as its own reach
    needs, with a periodic y of fewer cells than that reach spans scanned once each): the
    half list of a dense polydisperse cloud with clump members equals brute force (same-body
    pairs excluded).

    With 2 cells along a non-periodic axis the old scan (offsets 0 and +1 only along y)
    dropped the pairs whose lower-index sphere sat in the upper cell."""
    failures = []
    n_pairs = 0
    for k, n_cells in enumerate(cases.every_count()):
        c = cases.dense_cloud(100 + k, n_cells, periodic, n_bodies=160, max_members=4)
        pos, radius, body = c["pos"], c["radius"], c["body"]
        skin = cases.SKIN
        nl = VerletList(c["lower"], c["upper"], 2 * radius.max(), skin, c["period"], 3)
        cases.grid_for(nl, n_cells, c["lower"], c["upper"], divisions)
        nl.build(pos, radius, body)
        expected = cases.brute_pairs(pos, radius, body, skin, c["period"])
        listed = _listed_pairs(nl)
        if listed != expected:
            failures.append((n_cells, len(expected - listed), len(listed - expected)))
        n_pairs += len(expected)
        rows = np.repeat(np.arange(pos.shape[0]), np.diff(nl.row_start))
        assert np.all((np.diff(nl.neighbours) > 0) | (np.diff(rows) > 0))  # rows sorted
    assert not failures, f"(cells, missed pairs, extra pairs): {failures}"
    assert n_pairs > 64 * 300  # dense: hundreds of pairs per grid


def test_cell_offsets_visit_each_existing_cell_once():
    """The offsets scanned along one axis reach every cell within one of a sphere's own, each
    once (modulo the count along a periodic axis)."""
    for n in range(1, 7):
        for periodic in (False, True):
            lo, hi = cell_offsets(n, periodic)
            for c in range(n):
                seen = [c + o for o in range(lo, hi + 1)]
                if periodic:
                    seen = [s % n for s in seen]
                else:
                    seen = [s for s in seen if 0 <= s < n]
                want = (
                    {(c + o) % n for o in (-1, 0, 1)}
                    if periodic
                    else {s for s in (c - 1, c, c + 1) if 0 <= s < n}
                )
                assert sorted(seen) == sorted(want), (n, periodic, c, seen)


def test_contacts_match_brute_force_during_a_run_with_sorting_and_clumps():
    """A settling mixture of spheres and clumps in a periodic box: at many times the set of
    touching sphere pairs from the list equals brute force, and history survives sorting."""
    rng = np.random.default_rng(11)
    n = 300
    lo, hi = np.zeros(3), np.array([0.08, 0.04, 0.2])
    pos = np.column_stack(
        [rng.uniform(0.01, 0.07, n), rng.uniform(0, 0.04, n), rng.uniform(0.01, 0.19, n)]
    )
    templates = [sphere_template(), make_template("gravel2", 5)]
    shape = rng.integers(0, 2, n)
    d = rng.uniform(0.004, 0.006, n)
    b, s = build_bodies(pos, d, shape, templates, 2650.0, velocity=rng.normal(0, 0.2, (n, 3)))
    mat = ContactMaterial(2650.0, 5e6, 0.3, restitution=0.5, friction=0.5)
    from dem.walls import Wall

    walls = [
        Wall("floor", "plane", (0, 0, 0), (0, 0, 1)),
        Wall("x0", "plane", (0, 0, 0), (1, 0, 0)),
        Wall("x1", "plane", (0.08, 0, 0), (-1, 0, 0)),
    ]
    sim = Simulation(b, s, mat, 2e-5, lo, hi, walls=walls, periodic_y=True, sort_every=2)
    checked = 0
    for _ in range(15):
        sim.step(200)
        sp = sim.sph_pos
        r = sim.spheres.radius
        touching = cases.brute_pairs(sp, r, sim.spheres.body, 0.0, hi[1])
        listed = _listed_pairs(sim.neighbours)
        assert touching <= listed  # every touching pair is in the list
        # every touching pair carries a tangential history (it has slid at least a bit)
        rows = np.repeat(np.arange(s.n), np.diff(sim.neighbours.row_start))
        nz = np.abs(sim.neighbours.hist).sum(axis=1) > 0
        with_hist = set(zip(rows[nz].tolist(), sim.neighbours.neighbours[nz].tolist(), strict=True))
        assert with_hist <= touching  # a pair apart has its spring reset
        checked += len(touching)
    assert sim.neighbours.n_builds > 5
    assert checked > 50  # enough touching pairs were compared


def test_history_survives_a_sorting_rebuild():
    """Forcing a spatial sort + rebuild in the middle of a run changes nothing but the
    memory order: the next steps agree with an unsorted copy to round-off."""
    import copy

    rng = np.random.default_rng(5)
    lo, hi = np.zeros(3), np.array([0.05, 0.05, 0.1])
    g = np.arange(0.006, 0.045, 0.006)
    pos = np.array(np.meshgrid(g, g, g[:4], indexing="ij")).reshape(3, -1).T
    pos += rng.uniform(-5e-4, 5e-4, pos.shape)
    n = len(pos)
    b, s = build_bodies(pos, np.full(n, 0.005), np.zeros(n), [sphere_template()], 2650.0)
    mat = ContactMaterial(2650.0, 5e6, 0.3, restitution=0.5, friction=0.5)
    from dem.walls import Wall

    walls = [Wall("floor", "plane", (0, 0, 0), (0, 0, 1))]
    sim = Simulation(b, s, mat, 2e-5, lo, hi, walls=walls, sort_every=0)
    sim.step(6000)  # a settled, sheared pile with many sticking contacts
    assert np.count_nonzero(sim.neighbours.hist[:, 0]) > 50
    other = copy.deepcopy(sim)
    other.sort_every = 1
    other._builds_since_sort = 0
    other._rebuild()
    assert not np.array_equal(other.bodies.body_id, sim.bodies.body_id)  # really reordered
    sim.step(50)
    other.step(50)
    a = sim.snapshot()["velocity"]
    c = other.snapshot()["velocity"]
    assert np.max(np.abs(a - c)) < 1e-9 * np.max(np.abs(a)) + 1e-12


def test_dry_collapse_in_a_two_cell_walled_slice_creates_no_energy():
    """The issue's symptom at small scale: a block of 180 spheres collapsing in a walled
    slice two cells wide (y) under gravity. With contacts missed by the list, spheres pass
    into each other until a rebuild finds them deep in overlap and the repulsion creates
    energy (the old scan: +1.7 times the initial energy within 0.15 s). With every pair found,
    kinetic + potential + elastic energy only falls (restitution 0.5, friction 0.4)."""
    from dem.material import safe_time_step
    from dem.walls import Wall

    rng = np.random.default_rng(4)
    d_max = 6e-3
    skin = 0.1 * d_max
    width = 2.5 * (d_max + skin)  # two cells across y
    length, height, a = 0.08, 0.12, 6.2e-3
    xs = np.arange(0.5 * a, 0.035, a)
    ys = np.arange(0.5 * a, width - 0.5 * a + 1e-12, a)
    zs = np.arange(0.5 * a, 0.09, a)
    pos = np.array(np.meshgrid(xs, ys, zs, indexing="ij")).reshape(3, -1).T
    pos += rng.uniform(-2e-4, 2e-4, pos.shape)
    n = len(pos)
    d = rng.uniform(4e-3, d_max, n)
    d[0] = d_max
    mat = ContactMaterial(2650.0, 5e6, 0.3, restitution=0.5, friction=0.4, wall_friction=0.4)
    b, s = build_bodies(pos, d, np.zeros(n, int), [sphere_template()], mat.density)
    dt = safe_time_step(mat, 2e-3, mat.density * np.pi / 6 * 4e-3**3, 2.0).dt_safe
    walls = [
        Wall("floor", "plane", (0, 0, 0), (0, 0, 1)),
        Wall("x0", "plane", (0, 0, 0), (1, 0, 0)),
        Wall("x1", "plane", (length, 0, 0), (-1, 0, 0)),
        Wall("y0", "plane", (0, 0, 0), (0, 1, 0)),
        Wall("y1", "plane", (0, width, 0), (0, -1, 0)),
    ]
    sim = Simulation(
        b, s, mat, dt, np.zeros(3), (length, width, height), walls=walls, skin=skin,
        sort_every=5,
    )  # fmt: skip
    assert sim.neighbours.cutoff_n_cells[1] == 2  # two cut-offs across (the list: finer)

    def energy():
        return sim.kinetic_energy() + sim.potential_energy() + sim.elastic_energy()

    e = [energy()]
    for k in range(30):
        sim.run_until((k + 1) * 0.005)
        e.append(energy())
    rise = np.diff(e).max()
    assert rise < 1e-3 * e[0], f"energy rose by {rise / e[0]:.3g} of the initial energy"
    assert e[-1] < 0.95 * e[0]  # the block did collapse (and dissipate)


def test_list_tries_each_cell_division_and_keeps_the_fastest():
    """Builds 2 to 4 search with cells 1, 2 and 3 times finer than the cut-off, build 5 and
    on with the fastest of them; every build lists the same pairs (brute force), so the
    choice, which follows the machine's timing, cannot change a run."""
    import dem.neighbours as neighbours

    c = cases.dense_cloud(7, (3, 3, 3), True, n_bodies=160, max_members=4)
    pos, radius, body = c["pos"], c["radius"], c["body"]
    nl = VerletList(c["lower"], c["upper"], 2 * radius.max(), cases.SKIN, c["period"], 3)
    expected = cases.brute_pairs(pos, radius, body, cases.SKIN, c["period"])
    used = []
    for k in range(6):
        nl.build(pos, radius, body)
        used.append(nl.division)
        assert _listed_pairs(nl) == expected
        if k == 3:  # the round of trials is over: the times the choice is made from
            trials = dict(nl.search_time)
    assert used[:4] == [neighbours.CELL_DIVISIONS[-1], *neighbours.CELL_DIVISIONS]
    assert sorted(trials) == sorted(neighbours.CELL_DIVISIONS)
    assert used[4] == used[5] == min(trials, key=trials.get)
