"""Clump templates and union mass properties against closed forms and Monte Carlo.

Run with ``-s`` to see the template quality table (extents, volume and shape errors of the
Table-2 shapes for k = 3, 5, 8, 12).
"""

import math

import numpy as np
import pytest

from dem.shapes import (
    SHAPE_AXES,
    SHAPE_NAMES,
    TARGET_VOLUME,
    make_template,
    template_table,
    union_mass_properties,
)
from dem.union_volume import union_ellipsoid_overlap

GRAVELS = SHAPE_NAMES[1:]


def _slab_of_sphere(radius, lo, hi):
    """Closed-form integrals over the part lo <= s <= hi of a sphere centred at s = 0.

    Returns (volume, int s dV, int s^2 dV, int y^2 dV) with y any transverse axis.
    """

    def prim(s):
        r2 = radius * radius
        return np.array(
            [
                math.pi * (r2 * s - s**3 / 3.0),
                math.pi * (r2 * s**2 / 2.0 - s**4 / 4.0),
                math.pi * (r2 * s**3 / 3.0 - s**5 / 5.0),
                math.pi / 4.0 * (r2 * r2 * s - 2.0 * r2 * s**3 / 3.0 + s**5 / 5.0),
            ]
        )

    return prim(hi) - prim(lo)


def _two_sphere_closed_form(c1, r1, axis, dist, r2):
    """Volume, centroid and inertia tensor of two overlapping spheres (closed form).

    The union splits at the radical plane into two sphere slabs; both are integrated
    exactly along the axis, and the parallel-axis theorem moves them to the centroid.
    """
    t = (dist * dist + r1 * r1 - r2 * r2) / (2.0 * dist)
    v1, s1, q1, y1 = _slab_of_sphere(r1, -r1, t)
    v2, s2l, q2l, y2 = _slab_of_sphere(r2, t - dist, r2)
    s2 = s2l + dist * v2
    q2 = q2l + 2.0 * dist * s2l + dist * dist * v2
    vol = v1 + v2
    sbar = (s1 + s2) / vol
    c_ss = q1 + q2 - vol * sbar * sbar
    c_yy = y1 + y2
    n = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    nn = np.outer(n, n)
    inertia = 2.0 * c_yy * nn + (c_ss + c_yy) * (np.eye(3) - nn)
    return vol, np.asarray(c1) + sbar * n, inertia


def test_single_sphere_matches_closed_form():
    centre = np.array([[0.11, -0.23, 0.31]])
    radius = 0.37
    vol, cen, inertia = union_mass_properties(centre, [radius])
    v_exact = 4.0 / 3.0 * math.pi * radius**3
    assert vol == pytest.approx(v_exact, rel=1e-10)
    np.testing.assert_allclose(cen, centre[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(inertia, 0.4 * v_exact * radius**2 * np.eye(3), atol=1e-12)


@pytest.mark.parametrize(
    ("axis", "dist", "r2"),
    [((1.0, 0.0, 0.0), 0.6, 0.4), ((0.3, -0.5, 0.8), 0.6, 0.4), ((0.0, 1.0, 1.0), 0.25, 0.45)],
)
def test_two_overlapping_spheres_match_lens_and_parallel_axis(axis, dist, r2):
    c1 = np.array([0.05, 0.1, -0.2])
    r1 = 0.5
    n = np.asarray(axis) / np.linalg.norm(axis)
    offsets = np.array([c1, c1 + dist * n])
    vol, cen, inertia = union_mass_properties(offsets, [r1, r2])
    # lens (intersection) formula for the volume
    lens = (
        math.pi
        * (r1 + r2 - dist) ** 2
        * (dist**2 + 2 * dist * r2 - 3 * r2**2 + 2 * dist * r1 + 6 * r1 * r2 - 3 * r1**2)
        / (12.0 * dist)
    )
    v_lens = 4.0 / 3.0 * math.pi * (r1**3 + r2**3) - lens
    v_cf, cen_cf, inertia_cf = _two_sphere_closed_form(c1, r1, n, dist, r2)
    assert v_cf == pytest.approx(v_lens, rel=1e-13)  # the two closed forms agree
    # the brief asks for 1e-4; the integrator reaches round-off
    assert vol == pytest.approx(v_lens, rel=1e-10)
    np.testing.assert_allclose(cen, cen_cf, rtol=0, atol=1e-10 * r1)
    np.testing.assert_allclose(inertia, inertia_cf, rtol=0, atol=1e-10 * np.abs(inertia_cf).max())
    # the sum of the spheres would be far off: the test can tell
    assert abs(4.0 / 3.0 * math.pi * (r1**3 + r2**3) / vol - 1.0) > 0.05


def test_integration_converges_for_a_dense_clump():
    rng = np.random.default_rng(1)
    offsets = rng.normal(scale=0.25, size=(12, 3))
    radii = rng.uniform(0.2, 0.4, size=12)
    v8, c8, i8 = union_mass_properties(offsets, radii, n_samples=8)
    v24, c24, i24 = union_mass_properties(offsets, radii, n_samples=24)
    assert v8 == pytest.approx(v24, rel=1e-12)
    np.testing.assert_allclose(c8, c24, rtol=0, atol=1e-12)
    np.testing.assert_allclose(i8, i24, rtol=0, atol=1e-12 * np.abs(i24).max())
    # translation and member order do not change the result
    perm = rng.permutation(12)
    vt, ct, it = union_mass_properties(offsets[perm] + [1.5, -2.0, 0.7], radii[perm])
    assert vt == pytest.approx(v8, rel=1e-12)
    np.testing.assert_allclose(ct, c8 + [1.5, -2.0, 0.7], rtol=0, atol=1e-12)
    np.testing.assert_allclose(it, i8, rtol=0, atol=1e-11 * np.abs(i8).max())


def _monte_carlo(offsets, radii, about, n_points, seed):
    """Seeded Monte-Carlo estimates (and 1-sigma errors) of V, int r dV and the inertia."""
    rng = np.random.default_rng(seed)
    lo = (offsets - radii[:, None]).min(axis=0)
    hi = (offsets + radii[:, None]).max(axis=0)
    box = float(np.prod(hi - lo))
    sums = np.zeros(10)
    sq = np.zeros(10)
    done = 0
    while done < n_points:
        m = min(200_000, n_points - done)
        p = lo + (hi - lo) * rng.random((m, 3))
        inside = np.zeros(m, dtype=bool)
        for c, r in zip(offsets, radii, strict=True):
            inside |= ((p - c) ** 2).sum(axis=1) < r * r
        q = (p - about) * inside[:, None]
        x, y, z = q.T
        f = np.column_stack(
            [inside, x, y, z, y * y + z * z, x * x + z * z, x * x + y * y, -x * y, -x * z, -y * z]
        ).astype(float)
        sums += f.sum(axis=0)
        sq += (f * f).sum(axis=0)
        done += m
    mean = sums / n_points
    sigma = np.sqrt(np.maximum(sq / n_points - mean * mean, 0.0) / n_points)
    return box * mean, box * sigma


@pytest.mark.parametrize("source", ["random", "gravel4"])
def test_clump_mass_and_inertia_match_monte_carlo(source):
    if source == "random":
        rng = np.random.default_rng(7)
        offsets = rng.normal(scale=0.25, size=(6, 3))
        radii = rng.uniform(0.2, 0.4, size=6)
        vol, cen, inertia = union_mass_properties(offsets, radii)
    else:
        t = make_template(source, 8)
        offsets, radii = np.asarray(t.sphere_offsets), np.asarray(t.sphere_radii)
        vol, cen = t.volume, np.zeros(3)
        inertia = np.diag(t.inertia)
    est, sig = _monte_carlo(offsets, radii, cen, 800_000, seed=11)
    exact = np.array(
        [
            vol,
            0.0,
            0.0,
            0.0,
            inertia[0, 0],
            inertia[1, 1],
            inertia[2, 2],
            inertia[0, 1],
            inertia[0, 2],
            inertia[1, 2],
        ]
    )
    assert np.all(sig > 0.0)
    z = np.abs(est - exact) / sig
    assert np.all(z < 3.0), f"MC deviations in sigma: {np.round(z, 2)}"
    # MC is sharp enough to reject the sum-of-spheres mass
    sum_vol = 4.0 / 3.0 * math.pi * float(np.sum(radii**3))
    assert abs(sum_vol - est[0]) > 30.0 * sig[0]


@pytest.mark.parametrize("name", GRAVELS)
@pytest.mark.parametrize("k", [3, 8, 12])
def test_template_is_in_its_principal_frame(name, k):
    t = make_template(name, k)
    assert t.n_spheres == k
    assert t.sphere_offsets.shape == (k, 3)
    assert t.sphere_radii.shape == (k,)
    vol, cen, inertia = union_mass_properties(t.sphere_offsets, t.sphere_radii, n_samples=16)
    scale = np.abs(np.diag(inertia)).max()
    off = inertia - np.diag(np.diag(inertia))
    assert np.abs(off).max() < 1e-8 * scale
    np.testing.assert_allclose(np.diag(inertia), t.inertia, rtol=1e-9)
    assert np.linalg.norm(cen) < 1e-10
    assert vol == pytest.approx(TARGET_VOLUME, rel=1e-10)
    assert t.volume == pytest.approx(TARGET_VOLUME, rel=1e-10)
    assert t.volume_error < 1e-9
    # x is the longest extent, then y, then z; the smallest moment is about x
    assert t.extents[0] >= t.extents[1] >= t.extents[2]
    assert t.inertia[0] <= t.inertia[1] <= t.inertia[2]
    # bounding box measured directly
    box = (t.sphere_offsets + t.sphere_radii[:, None]).max(axis=0) - (
        t.sphere_offsets - t.sphere_radii[:, None]
    ).min(axis=0)
    np.testing.assert_allclose(box, t.extents, rtol=1e-12)


def test_template_table_errors_fall_with_k():
    ks = (3, 5, 8, 12)
    rows = template_table(ks)
    assert len(rows) == len(GRAVELS) * len(ks)
    print()
    print(
        f"{'shape':8s} {'k':>3s} {'ext.err':>8s} {'vol.err':>8s} {'vol.mis':>8s} "
        f"{'symdiff':>8s} {'bound':>7s} {'I.err':>7s} {'sum/U':>6s} {'r_min':>6s} {'s':>5s}"
    )
    for r in rows:
        print(
            f"{r['shape']:8s} {r['k']:3d} {r['max_extents_error']:8.4f} "
            f"{r['volume_error']:8.1e} {r['volume_mismatch_before_scaling']:+8.4f} "
            f"{r['symdiff_fraction']:8.4f} {r['symdiff_lower_bound']:7.4f} "
            f"{r['max_inertia_error']:7.4f} {r['sum_over_union']:6.2f} "
            f"{r['min_radius']:6.3f} {r['build_seconds']:5.2f}"
        )
    by = {(r["shape"], r["k"]): r for r in rows}
    for name in GRAVELS:
        axes = np.array(SHAPE_AXES[name])
        bound = abs(1.0 - 1.0 / float(np.prod(axes)))
        for k in ks:
            r = by[(name, k)]
            assert r["volume_error"] < 1e-9
            assert r["symdiff_lower_bound"] == pytest.approx(bound, rel=1e-9)
            # a shape of volume pi/6 cannot beat the bound; the column grid is good to 2e-3
            assert r["symdiff_fraction"] > bound - 2e-3
            assert r["sum_over_union"] > 1.0
            assert r["min_radius"] >= 0.15 - 1e-9
        assert by[(name, 12)]["symdiff_fraction"] < by[(name, 3)]["symdiff_fraction"]
        for k in (8, 12):
            assert by[(name, k)]["max_extents_error"] < 2e-3
        assert by[(name, 12)]["symdiff_fraction"] < bound + 0.05


def test_sphere_template_is_one_exact_sphere():
    for k in (1, 8):
        t = make_template("sphere", k)
        assert t.n_spheres == 1
        np.testing.assert_allclose(t.sphere_offsets, np.zeros((1, 3)), atol=1e-15)
        assert t.sphere_radii[0] == pytest.approx(0.5, rel=1e-12)
        np.testing.assert_allclose(t.inertia, np.full(3, math.pi / 60.0), rtol=1e-10)
        np.testing.assert_allclose(t.extents, np.ones(3), rtol=1e-12)
        assert t.report["symdiff_fraction"] < 2e-3
        assert t.report["sum_over_union"] == pytest.approx(1.0, rel=1e-10)


def test_gravel_with_one_sphere_is_the_sphere():
    t = make_template("gravel3", 1)
    assert t.n_spheres == 1
    np.testing.assert_allclose(t.extents, np.ones(3), rtol=1e-12)
    assert t.report["max_extents_error"] == pytest.approx(1.0 - 1.0 / 1.49, rel=1e-9)


def test_templates_are_cached_deterministic_and_read_only():
    t = make_template("gravel2", 5)
    assert make_template("gravel2", 5) is t
    fresh = make_template.__wrapped__("gravel2", 5)
    np.testing.assert_array_equal(fresh.sphere_offsets, t.sphere_offsets)
    np.testing.assert_array_equal(fresh.sphere_radii, t.sphere_radii)
    with pytest.raises(ValueError):
        t.sphere_offsets[0, 0] = 1.0


def test_ellipsoid_overlap_kernel():
    c = np.zeros(1)
    # a sphere that is its own ellipsoid: no symmetric difference
    vol, shared = union_ellipsoid_overlap(c, c, c, np.array([0.5]), 0.5, 0.5, 0.5, 400)
    assert vol == pytest.approx(math.pi / 6.0, rel=2e-4)
    assert shared == pytest.approx(vol, rel=1e-12)
    # a sphere inside a larger ellipsoid shares all of itself; one outside shares nothing
    vol, shared = union_ellipsoid_overlap(c, c, c, np.array([0.3]), 0.6, 0.5, 0.4, 400)
    assert shared == pytest.approx(vol, rel=1e-12)
    far = np.array([2.0])
    vol, shared = union_ellipsoid_overlap(far, c, c, np.array([0.3]), 0.6, 0.5, 0.4, 400)
    assert vol == pytest.approx(4.0 / 3.0 * math.pi * 0.027, rel=1e-3)
    assert shared == 0.0


def test_bad_input_is_rejected():
    with pytest.raises(ValueError):
        make_template("gravel9", 5)
    with pytest.raises(ValueError):
        make_template("gravel1", 0)
    with pytest.raises(ValueError):
        union_mass_properties(np.zeros((2, 3)), [0.5, -0.1])
    with pytest.raises(ValueError):
        union_mass_properties(np.zeros((2, 2)), [0.5, 0.1])


def test_sphere_template_is_exactly_isotropic():
    """The integrator's one exact rotation for isotropic bodies needs equal moments to the
    bit; the union-volume integration gave moments differing in the last digits, which sent
    every sphere through the general splitting (sphere beds 30 % slower)."""
    from dem.shapes import make_template
    from dem.state import sphere_template

    t = sphere_template()
    assert t.inertia[0] == t.inertia[1] == t.inertia[2]
    assert t.inertia[0] == pytest.approx(0.1 * np.pi / 6.0, rel=1e-12)
    g = make_template("gravel1", 5)  # a gravel's moments stay distinct
    assert len(set(g.inertia.tolist())) == 3


# --- the shipped template table ------------------------------------------------------------

SHIPPED_K = range(2, 65)
EXTENTS_BOUND = {2: 0.25, 3: 0.015}
"""Largest relative extents error of the shipped templates by k (2.5e-3 from k = 4 on):
two spheres cannot have three different axes, three only nearly."""


def test_gravel_templates_are_read_from_the_shipped_table():
    """Runs load the templates (same physics on every machine); they are not optimised."""
    from dem.template_data import DATA_FILE, load_record

    assert DATA_FILE.is_file()
    for name in GRAVELS:
        for k in (2, 5, 12, 64):
            t = make_template(name, k)
            rec = load_record(name, k)
            assert t.report["source"] == "shipped"
            # the exact floats of the file, bit for bit
            assert t.sphere_offsets.tolist() == rec["sphere_offsets"]
            assert t.sphere_radii.tolist() == rec["sphere_radii"]
            assert t.inertia.tolist() == rec["inertia"]
    assert make_template("sphere", 1).report["source"] == "computed"


def test_every_shipped_template_has_the_mass_properties_of_its_members():
    """Each of the 4 x 63 records: the union of its members has volume pi/6, its centroid at
    0 and the shipped principal moments, the box of the members is the shipped extents, and
    the construction targets hold (the checks a rebuild on any machine must pass too)."""
    from dem.template_data import load_record

    for name in GRAVELS:
        axes = np.array(SHAPE_AXES[name])
        for k in SHIPPED_K:
            rec = load_record(name, k)
            c = np.array(rec["sphere_offsets"])
            r = np.array(rec["sphere_radii"])
            assert c.shape == (k, 3) and r.shape == (k,)
            vol, cen, inertia = union_mass_properties(c, r)
            scale = np.abs(np.diag(inertia)).max()
            assert vol == pytest.approx(TARGET_VOLUME, rel=1e-10), (name, k)
            assert np.linalg.norm(cen) < 1e-10
            np.testing.assert_allclose(np.diag(inertia), rec["inertia"], rtol=1e-9)
            assert np.abs(inertia - np.diag(np.diag(inertia))).max() < 1e-8 * scale
            box = (c + r[:, None]).max(axis=0) - (c - r[:, None]).min(axis=0)
            np.testing.assert_allclose(box, rec["extents"], rtol=1e-12)
            assert r.min() >= 0.15 - 1e-12
            ext_err = np.abs(box / axes - 1.0).max()
            assert ext_err == pytest.approx(rec["report"]["max_extents_error"], rel=1e-9)
            assert ext_err < EXTENTS_BOUND.get(k, 2.5e-3), (name, k, ext_err)


def test_a_rebuild_meets_the_shipped_targets():
    """The optimiser that made the table still makes templates of the same quality.

    Its members are not compared bit for bit: the fit is chaotic in the last bits of its
    input (axes scaled by 1 + 1e-13 move members by up to 0.9 d), so only the machine and
    library versions that wrote the table reproduce it exactly (``python -m
    dem.template_rebuild --check`` reports the difference there)."""
    from dem.shapes import build_template
    from dem.template_data import load_record

    for name, k in (("gravel2", 5), ("gravel4", 8)):
        fresh = build_template(name, k)
        shipped = load_record(name, k)["report"]
        assert fresh.volume_error < 1e-9
        # the layout search accepts a start by its extents in its own frame, and the turn to
        # the principal frame can widen the box: 3 of 140 rebuilds with axes x (1 + j 1e-13)
        # ended between 2.0e-3 and 7.1e-3, so a rebuild elsewhere is held to 1e-2 (the
        # shipped table itself to 2.5e-3, above)
        assert fresh.report["max_extents_error"] < 1e-2
        assert fresh.report["min_radius"] >= 0.15 - 1e-12
        # the shape error within the column grid's resolution of the shipped one
        assert fresh.report["symdiff_fraction"] == pytest.approx(
            shipped["symdiff_fraction"], abs=0.02
        )


def test_a_foreign_or_missing_template_table_is_refused(tmp_path):
    from dem.template_data import TemplateDataError, load_record

    with pytest.raises(TemplateDataError, match="missing"):
        load_record("gravel1", 5, tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "other"}')
    with pytest.raises(TemplateDataError, match="not a gravelfoam-clump-templates"):
        load_record("gravel1", 5, bad)
    from dem.template_data import DATA_FILE

    with pytest.raises(TemplateDataError, match="no shipped clump template"):
        load_record("gravel1", 65, DATA_FILE)
