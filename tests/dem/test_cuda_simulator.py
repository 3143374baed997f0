"""The CUDA DEM path (``dem.cuda``) against the CPU path, on the CUDA simulator.

``NUMBA_ENABLE_CUDASIM=1`` must be set before numba is imported, so the comparison runs in
a subprocess: this file run as a script builds one small bed of 24 polydisperse spheres
thrown at a floor and two side walls (periodic in y, spinning, colliding with each other),
advances it with :class:`dem.simulation.Simulation` and :class:`dem.cuda.CudaSimulation`
from the same initial state, and prints both end states and the counters as JSON. It does
so twice: with the sliding law only (rolling resistance off), and with rolling resistance,
fluid loads (an explicit force and torque and an implicit drag toward a fluid velocity) and
walls of their own materials (a rigid floor of restitution 0.3, a side wall four times
stiffer than the spheres).
Run with the argument ``verlet`` it instead compares the device neighbour list with brute
force on small grids (1 to 4 cells along each axis, walled and periodic in y).

Why not bitwise equal: the CPU path evaluates each pair once (half list) and adds the
partner's share into its row, the device path evaluates it from both sides and sums each
row in partner order, so the sums round differently; and on the simulator the device
functions run as plain Python floats while the CPU kernels fuse multiply-adds. Differences
start at one ulp and grow with each collision; after a few hundred steps they are ~1e-14
relative, far below the tolerance used here (1e-9 relative), while a 1 % change of the
friction coefficient moves the end state by more than 1e-4 relative.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
TOL = 1e-9  # relative to the diameter, the largest speed, the largest spin


def _bed(rolling_friction, friction=0.5, wall_materials=False):
    """The small test bed: bodies, spheres, material, domain and walls (with
    ``wall_materials``, a rigid floor and a stiffer side wall x1)."""
    from dem.material import ContactMaterial
    from dem.state import build_bodies, sphere_template
    from dem.walls import Wall

    rng = np.random.default_rng(20261212)
    nx, ny, nz, a = 4, 3, 2, 2.5e-3
    idx = np.array([(i, j, k) for k in range(nz) for j in range(ny) for i in range(nx)])
    n = idx.shape[0]
    pos = np.array([1.5e-3, 1.25e-3, 1.4e-3]) + a * idx + rng.uniform(-0.25e-3, 0.25e-3, (n, 3))
    diam = rng.uniform(1.6e-3, 2.4e-3, n)
    vel = rng.uniform(-0.5, 0.5, (n, 3)) + np.array([0.0, 0.0, -0.8])
    spin = rng.uniform(-200.0, 200.0, (n, 3))
    mat = ContactMaterial(
        density=2500.0,
        youngs_modulus=5e6,
        poisson_ratio=0.3,
        restitution=0.5,
        friction=friction,
        wall_friction=0.4,
        rolling_friction=rolling_friction,
    )
    lower = np.zeros(3)
    upper = np.array([nx * a + 0.5e-3, ny * a, 10e-3])
    floor = {"rigid": True, "restitution": 0.3} if wall_materials else {}
    side = {"youngs_modulus": 2e7, "poisson_ratio": 0.25} if wall_materials else {}
    walls = [
        Wall("floor", "plane", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), **floor),
        Wall("x0", "plane", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
        Wall("x1", "plane", (upper[0], 0.0, 0.0), (-1.0, 0.0, 0.0), **side),
    ]
    bodies, spheres = build_bodies(
        pos, diam, np.zeros(n, int), [sphere_template()], mat.density, vel, spin
    )
    kwargs = dict(walls=walls, periodic_y=True, skin=0.3 * diam.max(), sort_every=3)
    return bodies, spheres, mat, lower, upper, kwargs


def _fluid_loads(n):
    """Seeded fluid loads of the order of the spheres' weight (1e-4 N) and drag."""
    rng = np.random.default_rng(7)
    return {
        "force": rng.uniform(-2e-4, 2e-4, (n, 3)),
        "torque": rng.uniform(-1e-7, 1e-7, (n, 3)),
        "beta": rng.uniform(0.0, 5e-3, n),
        "fluid_velocity": rng.uniform(-0.2, 0.2, (n, 3)),
    }


def _case(rolling_friction, n_steps, fluid=False, wall_materials=False):
    """Run one bed on both paths; return the end states and counters (JSON-ready).

    With ``fluid`` both get the same fluid loads (force, torque, implicit drag); with
    ``wall_materials`` the walls have their own materials (:func:`_bed`)."""
    from dem.cuda import CudaSimulation
    from dem.simulation import Simulation

    dt = 1e-5
    out = {}
    b, s, mat, lo, hi, kw = _bed(rolling_friction, wall_materials=wall_materials)
    out["start"] = {"position": b.position.tolist()}
    out["diameter"] = float(b.diameter.max())
    cpu = Simulation(b, s, mat, dt, lo, hi, **kw)
    ke0 = cpu.kinetic_energy()
    if fluid:
        cpu.set_fluid_loads(**_fluid_loads(b.n))
    cpu.step(n_steps)
    b, s, mat, lo, hi, kw = _bed(rolling_friction, wall_materials=wall_materials)
    t0 = time.perf_counter()
    gpu = CudaSimulation(b, s, mat, dt, lo, hi, block=24, **kw)
    if fluid:
        gpu.set_fluid_loads(**_fluid_loads(b.n))
    contacts = []
    for _ in range(n_steps // 10):
        gpu.step(10)
        contacts.append(_contacts(gpu))
    out["device_seconds"] = time.perf_counter() - t0
    out["cpu"] = {k: v.tolist() for k, v in cpu.snapshot().items()}
    out["gpu"] = {k: v.tolist() for k, v in gpu.snapshot().items()}
    out["kinetic_energy"] = [ke0, cpu.kinetic_energy(), gpu.kinetic_energy()]
    out["builds"] = [cpu.neighbours.n_builds, gpu.n_builds]
    out["sorts"] = gpu.n_sorts
    out["pairs_listed"] = [cpu.neighbours.n_pairs, gpu.n_pairs]
    out["max_contacts"] = max(contacts)
    # the same bed with 1 % more friction, to show what the tolerance can tell apart
    b, s, mat, lo, hi, kw = _bed(rolling_friction, 0.505, wall_materials)
    other = Simulation(b, s, mat, dt, lo, hi, **kw)
    if fluid:
        other.set_fluid_loads(**_fluid_loads(b.n))
    other.step(n_steps)
    out["cpu_friction_plus_1pc"] = {k: v.tolist() for k, v in other.snapshot().items()}
    return out


def _contacts(gpu):
    """Sphere pairs and sphere-wall pairs with a non-zero tangential spring on the device."""
    n_nbr = gpu.n_nbr.copy_to_host()
    listed = np.arange(gpu.width)[:, None] < n_nbr[None, :]
    touching = np.any(gpu.hist.copy_to_host() != 0.0, axis=1) & listed
    pairs = int(np.count_nonzero(touching)) // 2
    walls = int(np.count_nonzero(np.any(gpu.wall_hist.copy_to_host() != 0.0, axis=1)))
    return pairs + walls


def _scan_mismatches(repeats=8):
    """Device prefix sums against ``numpy.cumsum``: the lengths that came out wrong.

    Lengths cover one partial block, exactly one block, one more, and the two- and
    three-level recursion; each is scanned ``repeats`` times with a new seeded array, so a
    scheduling race (the simulator starts one Python thread per CUDA thread) shows up."""
    from numba import cuda

    from dem.cuda.scan import SCAN_BLOCK, inclusive_scan

    rng = np.random.default_rng(11)
    bad = []
    for n in (1, SCAN_BLOCK - 1, SCAN_BLOCK, SCAN_BLOCK + 1, 5 * SCAN_BLOCK + 3, 1100):
        for _ in range(repeats):
            host = rng.integers(0, 40, n).astype(np.int64)
            dev = cuda.to_device(host)
            inclusive_scan(dev)
            if not np.array_equal(dev.copy_to_host(), np.cumsum(host)):
                bad.append(n)
    return bad


def _load_cases():
    """The shared cloud helpers (``neighbour_cases.py``), loaded from their path (the suite
    imports in importlib mode, so the test folder is not on ``sys.path``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "dem_neighbour_cases", Path(__file__).with_name("neighbour_cases.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _device_pairs(cloud, n_cells, block=32):
    """The device neighbour list of a cloud (:mod:`dem.cuda.cells`) as a set of ordered pairs.

    The cell list and the list are built by the kernels of :class:`dem.cuda.CudaSimulation`
    on the grid the CPU path chooses (forced where :func:`neighbour_cases.grid_for` says so);
    the rows are as wide as the cloud, so none overflows."""
    from numba import cuda

    from dem.cuda.cells import CellGrid, find_neighbours
    from dem.cuda.target import blocks
    from dem.neighbours import VerletList

    cases = _load_cases()
    pos, radius = cloud["pos"], cloud["radius"]
    lower, upper, period = cloud["lower"], cloud["upper"], cloud["period"]
    n = pos.shape[0]
    nl = VerletList(lower, upper, 2 * radius.max(), cases.SKIN, period, 3)
    cases.grid_for(nl, n_cells, lower, upper)
    state = np.zeros((n, 12))
    state[:, 0:3] = pos
    state[:, 3] = radius
    state = cuda.to_device(state)
    grid = CellGrid(nl.lower, nl.cutoff_inv_cell, nl.cutoff_n_cells, period, n, block)
    grid.bin(state)
    width, h = n, 3
    nbr = cuda.device_array((width, n), dtype=np.int32)
    key = cuda.device_array((width, n), dtype=np.int64)
    hist = cuda.device_array((width, h, n))
    n_nbr = cuda.device_array(n, dtype=np.int32)
    flags = cuda.to_device(np.zeros(4, dtype=np.int64))
    old_n = cuda.to_device(np.zeros(n, dtype=np.int32))
    old_key = cuda.to_device(np.full((1, n), -1, dtype=np.int64))
    old_hist = cuda.to_device(np.zeros((1, h, n)))
    uid = cuda.to_device(np.arange(n, dtype=np.int64))
    find_neighbours[blocks(n, block)](
        state, grid.lower, grid.inv_cell, grid.n_cells, grid.period_y, cases.SKIN,
        grid.cell_start, grid.items, uid, old_n, old_key, old_hist, nbr, key, n_nbr, hist,
        flags,
    )  # fmt: skip
    rows = n_nbr.copy_to_host()
    table = nbr.copy_to_host()
    pairs = set()
    for i in range(n):
        row = table[: rows[i], i]
        assert np.all(np.diff(row) > 0), "device row not ascending"
        pairs.update((i, int(j)) for j in row)
    return pairs


def _verlet_mismatches():
    """Device neighbour lists of seeded dense clouds of plain spheres (the device path runs
    no clumps) against brute force, on 13 grids with 1 to 4 cells along every axis, walled
    and periodic in y: the grids where they differ, with the missed and extra pairs."""
    cases = _load_cases()
    bad, n_pairs = [], 0
    for periodic in (False, True):
        for k, n_cells in enumerate(cases.each_axis_count()):
            cloud = cases.dense_cloud(300 + k, n_cells, periodic, n_bodies=60, max_members=1)
            half = cases.brute_pairs(
                cloud["pos"], cloud["radius"], cloud["body"], cases.SKIN, cloud["period"]
            )
            expected = half | {(j, i) for i, j in half}  # the device list is a full list
            listed = _device_pairs(cloud, n_cells)
            n_pairs += len(half)
            if listed != expected:
                missed, extra = len(expected - listed), len(listed - expected)
                bad.append([periodic, list(n_cells), missed, extra])
    return {"mismatches": bad, "pairs": n_pairs}


def main(args=()):
    """Run both cases on the simulator and print them as one JSON line; with the argument
    ``verlet``, only the neighbour lists on small grids (:func:`_verlet_mismatches`)."""
    sys.setswitchinterval(5e-5)  # the simulator runs one Python thread per CUDA thread
    from dem.cuda import on_simulator

    assert on_simulator(), "set NUMBA_ENABLE_CUDASIM=1"
    if "verlet" in args:
        print(json.dumps(_verlet_mismatches()))
        return
    out = {"scan_mismatches": _scan_mismatches()}
    out["sliding"] = _case(0.0, 300)
    out["rolling"] = _case(0.2, 200, fluid=True, wall_materials=True)
    print(json.dumps(out))


@pytest.fixture(scope="module")
def runs():
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve())],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _relative_errors(a, b, d):
    """Largest differences of two snapshots, each over its scale (d, speed, spin, 1)."""
    a = {k: np.asarray(v) for k, v in a.items()}
    b = {k: np.asarray(v) for k, v in b.items()}
    v_max = np.abs(a["velocity"]).max()
    w_max = np.abs(a["angular_velocity"]).max()
    return {
        "position": np.abs(a["position"] - b["position"]).max() / d,
        "velocity": np.abs(a["velocity"] - b["velocity"]).max() / v_max,
        "angular_velocity": np.abs(a["angular_velocity"] - b["angular_velocity"]).max() / w_max,
        "quaternion": np.abs(a["quaternion"] - b["quaternion"]).max(),
    }


def test_device_prefix_sum_is_exact_on_every_repeat(runs):
    assert runs["scan_mismatches"] == [], "lengths whose device scan differs from cumsum"


@pytest.mark.parametrize("case", ["sliding", "rolling"])
def test_device_path_follows_cpu_trajectory(runs, case):
    r = runs[case]
    d = r["diameter"]
    err = _relative_errors(r["cpu"], r["gpu"], d)
    for name, e in err.items():
        assert e < TOL, f"{case}: {name} differs by {e:.3g} (relative) from the CPU path"
    # the tolerance separates real changes: 1 % more friction moves the end state by far more
    moved = _relative_errors(r["cpu"], r["cpu_friction_plus_1pc"], d)
    assert max(moved.values()) > 1e5 * TOL
    # same kinetic energy (to round-off), which collisions and friction lowered a lot
    ke0, ke_cpu, ke_gpu = r["kinetic_energy"]
    assert abs(ke_gpu - ke_cpu) < 1e-9 * ke0
    assert ke_cpu < 0.8 * ke0


@pytest.mark.parametrize("case", ["sliding", "rolling"])
def test_case_exercises_contacts_rebuilds_and_sorts(runs, case):
    r = runs[case]
    d = r["diameter"]
    start = np.asarray(r["start"]["position"])
    end = np.asarray(r["cpu"]["position"])
    # spheres travelled (a periodic wrap in y shows as a jump: use x and z)
    assert np.abs(end[:, [0, 2]] - start[:, [0, 2]]).max() > 0.5 * d
    cpu_builds, gpu_builds = r["builds"]
    assert gpu_builds == cpu_builds
    assert gpu_builds >= 5
    assert r["sorts"] >= 2  # the one before the first build and at least one more
    assert r["pairs_listed"][0] == r["pairs_listed"][1]
    assert r["max_contacts"] >= 10


def test_device_verlet_list_equals_brute_force_on_every_small_grid():
    """The device list on grids of 1 to 4 cells along each axis, walled and periodic in y,
    equals brute force (the old scan missed pairs with 2 walled cells along y)."""
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "verlet"],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["mismatches"] == [], "[periodic, cells, missed, extra] of the grids that differ"
    assert out["pairs"] > 1500  # enough pairs were compared


def test_bench_script_says_no_gpu_without_device():
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "bench_gpu.py"), "--sizes", "100"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    try:
        from numba import cuda

        has_gpu = cuda.is_available()
    except Exception:
        has_gpu = False
    if has_gpu:
        pytest.skip("a CUDA device is present")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "no GPU" in proc.stdout


def test_bench_script_runs_on_simulator():
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    tiny = ["--sizes", "40", "--steps", "3", "--cpu-size", "40", "--cpu-steps", "3"]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "bench_gpu.py"), *tiny],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("gpu ")]
    assert len(lines) == 1
    assert "particle-steps/s" in lines[0]
    assert "cpu/gpu" in proc.stdout or "gpu/cpu" in proc.stdout


if __name__ == "__main__":
    main(sys.argv[1:])
