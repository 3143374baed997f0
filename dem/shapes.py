"""Particle shapes: the sphere and the four gravel clumps of the paper's Table 2.

A gravel particle is a rigid clump of ``k`` overlapping member spheres (the paper builds them
"by superposing several small spheres without gap"). For a shape with axis lengths
``a >= b >= c`` (Table 2, relative to the volume-equivalent diameter ``d``) a template is built
so that

* its bounding box in the principal frame measures ``a x b x c`` (x, y, z), and
* its union volume is ``pi / 6`` (so ``d`` is exactly the volume-equivalent diameter),

and otherwise it is as close as possible to the ellipsoid with axes ``a, b, c``: the member
spheres (centres and radii) minimise a smoothed symmetric-difference volume between the union
and that ellipsoid, with the extents and the volume as penalty terms whose targets are shifted
until they are met (a few outer passes). The start is deterministic: seeded k-means centres on
the ellipsoid's medial sheet (its focal ellipse) with the inscribed radii; for ``k <= 6`` two
wider start ellipses are tried as well and the layout with the smallest
``3 * max|extents error| + symmetric difference`` is kept. The ellipsoid with
the Table-2 axes holds 1-11 % more than ``pi / 6``; the union of spheres is dimpled, so both
targets can be met together.

Mass properties always come from the union (overlaps counted once), never from the sum of
the member spheres: :func:`union_mass_properties` integrates the union semi-analytically
(:mod:`dem.union_volume`, converged to round-off). The template is then translated to its
centroid, rotated into its principal frame (x along the longest extent, then y, z,
right-handed) and scaled to the exact volume ``pi / 6``.

Units: every length is relative to ``d``; multiply offsets and radii by ``d`` for metres,
the volume by ``d**3`` and the inertia by ``rho * d**5`` (kg m^2).

Runs never optimise: :func:`make_template` reads the gravel templates (k = 2 ... 64) from the
shipped table ``dem/data/clump_templates.json`` (:mod:`dem.template_data`), because the
optimisation is chaotic in the last bits of its input and would give another machine other
clumps; :func:`build_template` is the optimisation that made the table.

The spherical shape is always one sphere of radius 1/2 (one member is exact; more would only
cost contact checks), whatever ``n_spheres`` asks. A gravel shape with ``n_spheres = 1`` is
also the plain sphere (its errors against the ellipsoid are reported as for any ``k``).
"""

import math
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.optimize import minimize

from dem.shape_table import SHAPE_AXES, SHAPE_NAMES  # noqa: F401 (re-exported)
from dem.template_data import load_record
from dem.union_volume import (
    M_V,
    M_X,
    M_XX,
    M_XY,
    M_XZ,
    M_Y,
    M_YY,
    M_YZ,
    M_Z,
    M_ZZ,
    soft_shape_objective,
    union_ellipsoid_overlap,
    union_moments,
)

TARGET_VOLUME = math.pi / 6.0
"""Union volume of every template relative to ``d**3``."""

MIN_MEMBER_RADIUS = 0.15
"""Smallest member-sphere radius relative to ``d`` (it sets the DEM time step)."""

LAYOUT_SEED = 20240517
"""Seed of the k-means start of the layout optimisation (templates are deterministic)."""

_N_SOFT_POINTS = 5000  # sample points of the smoothed objective
_PENALTY_EXTENT = 300.0
_PENALTY_VOLUME = 300.0
_PENALTY_PRODUCTS = 30.0
_OUTER_PASSES = 3
_FIRST_PASS_EVALUATIONS = 250
_LATER_PASS_EVALUATIONS = 100
_MULTI_START_MAX_K = 6  # up to this k two wider starts are tried as well
_EXTRA_STARTS = 12  # further starts while the extents miss EXTENTS_TARGET
EXTENTS_TARGET = 2e-3
"""Largest relative extents error the layout search accepts without trying more starts."""
_REPORT_COLUMNS = 400


@dataclass(frozen=True, eq=False)
class ClumpTemplate:
    """A rigid clump of spheres in its principal body frame, relative to ``d``.

    Attributes
    ----------
    name : str
        Shape name (one of ``SHAPE_NAMES``).
    n_spheres : int
        Number of member spheres ``k``.
    sphere_offsets : ndarray, shape (k, 3)
        Member centres in the principal body frame, centroid at 0, relative to ``d``.
    sphere_radii : ndarray, shape (k,)
        Member radii relative to ``d``.
    volume : float
        Union volume relative to ``d**3`` (``pi / 6``).
    inertia : ndarray, shape (3,)
        Principal moments of inertia about x, y, z for unit density, relative to ``d**5``
        (kg m^2 = ``rho * d**5 * inertia``).
    extents : ndarray, shape (3,)
        Bounding-box lengths along x, y, z relative to ``d``.
    volume_error : float
        Relative error of the union volume against ``pi / 6`` (re-integrated independently
        with a doubled quadrature order).
    report : dict
        Quality numbers (see :func:`make_template`).
    """

    name: str
    n_spheres: int
    sphere_offsets: np.ndarray
    sphere_radii: np.ndarray
    volume: float
    inertia: np.ndarray
    extents: np.ndarray
    volume_error: float
    report: dict = field(default_factory=dict)

    @property
    def axes(self) -> tuple[float, float, float]:
        """Target axis lengths (a, b, c) of the shape, relative to ``d``."""
        return SHAPE_AXES[self.name]


def _gauss_rule(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1], shapes (n,) and (n,)."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def _check_spheres(offsets, radii) -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert a sphere set to float64 arrays (k, 3) and (k,)."""
    c = np.ascontiguousarray(offsets, dtype=np.float64)
    r = np.ascontiguousarray(radii, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3 or r.shape != (c.shape[0],) or c.shape[0] == 0:
        raise ValueError(f"need offsets (k, 3) and radii (k,), got {c.shape} and {r.shape}")
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(r > 0.0)):
        raise ValueError("sphere offsets must be finite and radii finite and positive")
    return c, r


def union_mass_properties(offsets, radii, n_samples: int = 8):
    """Volume, centroid and inertia tensor of the union of spheres (unit density).

    Overlaps are counted once. The union is integrated exactly across each slice
    ``x = const`` and with ``n_samples`` Gauss nodes per panel between the slice events
    along x, bisected adaptively (see :mod:`dem.union_volume`); the default reaches a
    relative error near 1e-15.

    Parameters
    ----------
    offsets : array_like, shape (k, 3)
        Sphere centres, m (or any length unit L).
    radii : array_like, shape (k,)
        Sphere radii, same unit.
    n_samples : int, optional
        Gauss-Legendre nodes per (sub-)panel along x (>= 2).

    Returns
    -------
    volume : float
        Union volume, L^3.
    centroid : ndarray, shape (3,)
        Centre of volume, L.
    inertia : ndarray, shape (3, 3)
        Inertia tensor about the centroid for unit density, L^5
        (``I = int (|r|^2 1 - r r^T) dV``).
    """
    c, r = _check_spheres(offsets, radii)
    if int(n_samples) < 2:
        raise ValueError(f"n_samples must be >= 2, got {n_samples}")
    ref = c.mean(axis=0)
    cs = c - ref
    nodes, weights = _gauss_rule(int(n_samples))
    m = union_moments(
        np.ascontiguousarray(cs[:, 0]),
        np.ascontiguousarray(cs[:, 1]),
        np.ascontiguousarray(cs[:, 2]),
        r,
        nodes,
        weights,
    )
    vol = m[M_V]
    g = np.array([m[M_X], m[M_Y], m[M_Z]]) / vol
    second = np.array(
        [
            [m[M_XX], m[M_XY], m[M_XZ]],
            [m[M_XY], m[M_YY], m[M_YZ]],
            [m[M_XZ], m[M_YZ], m[M_ZZ]],
        ]
    )
    second -= vol * np.outer(g, g)
    inertia = np.trace(second) * np.eye(3) - second
    return float(vol), g + ref, inertia


def _box_extents(offsets: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Bounding-box lengths (3,) of a sphere set."""
    return (offsets + radii[:, None]).max(axis=0) - (offsets - radii[:, None]).min(axis=0)


def _principal_rotation(offsets: np.ndarray, radii: np.ndarray, inertia: np.ndarray):
    """Rotation (3, 3) whose columns are the principal axes, ordered by decreasing extent.

    Each axis is signed so that its largest component is positive (the frame stays close
    to the construction frame); the third axis is flipped if needed for a right-handed frame.
    """
    _, vecs = np.linalg.eigh(inertia)
    proj = offsets @ vecs
    ext = (proj + radii[:, None]).max(axis=0) - (proj - radii[:, None]).min(axis=0)
    order = np.argsort(-ext, kind="stable")
    rot = vecs[:, order]
    for j in range(3):
        if rot[np.argmax(np.abs(rot[:, j])), j] < 0.0:
            rot[:, j] = -rot[:, j]
    if np.linalg.det(rot) < 0.0:
        rot[:, 2] = -rot[:, 2]
    return rot


class _LayoutOptimiser:
    """Fits ``k`` spheres to the ellipsoid with semi-axes ``semi`` (3,), relative to ``d``."""

    def __init__(self, semi: np.ndarray, k: int):
        self.semi = np.asarray(semi, dtype=np.float64)
        self.k = int(k)
        self.ell_vol = 4.0 / 3.0 * math.pi * float(np.prod(self.semi))
        half = 1.12 * self.semi
        h = (float(np.prod(2.0 * half)) / _N_SOFT_POINTS) ** (1.0 / 3.0)
        counts = np.maximum(np.ceil(2.0 * half / h).astype(int), 8)
        axes1d = [
            -half[j] + (np.arange(counts[j]) + 0.5) * (2.0 * half[j] / counts[j]) for j in range(3)
        ]
        gx, gy, gz = np.meshgrid(*axes1d, indexing="ij")
        self.px = np.ascontiguousarray(gx.ravel())
        self.py = np.ascontiguousarray(gy.ravel())
        self.pz = np.ascontiguousarray(gz.ravel())
        spacing = 2.0 * half / counts
        self.cell_vol = float(np.prod(spacing))
        self.tau = 0.6 * float(spacing.mean())
        q = np.sqrt((gx / semi[0]) ** 2 + (gy / semi[1]) ** 2 + (gz / semi[2]) ** 2).ravel()
        grad = np.sqrt(
            (gx / semi[0] ** 2) ** 2 + (gy / semi[1] ** 2) ** 2 + (gz / semi[2] ** 2) ** 2
        ).ravel()
        dist = (q - 1.0) * q / np.maximum(grad, 1e-12)
        self.ell = np.ascontiguousarray(1.0 / (1.0 + np.exp(np.clip(dist / self.tau, -40, 40))))
        self.prod_ref = TARGET_VOLUME * float(np.mean(self.semi**2))

    def initial_layout(self, sheet: tuple[float, float], seed: int) -> np.ndarray:
        """Start layout (k, 4): seeded k-means centres with inscribed radii.

        The centres are k-means centres of points spread uniformly over the ellipse with
        semi-axes ``sheet`` (x, y) in the plane z = 0 (the focal ellipse is the ellipsoid's
        medial sheet), jittered slightly in z; each radius is the distance to the ellipsoid.
        """
        rng = np.random.default_rng(seed)
        a, b, c = self.semi
        fa, fb = sheet
        m = 4000
        rad = np.sqrt(rng.random(m))
        ang = 2.0 * math.pi * rng.random(m)
        pts = np.column_stack([fa * rad * np.cos(ang), fb * rad * np.sin(ang)])
        cen = pts[rng.choice(m, self.k, replace=False)].copy()
        for _ in range(60):
            lab = np.argmin(((pts[:, None, :] - cen[None, :, :]) ** 2).sum(axis=2), axis=1)
            for j in range(self.k):
                sel = pts[lab == j]
                if len(sel):
                    cen[j] = sel.mean(axis=0)
        centres = np.column_stack([cen, 0.01 * c * rng.standard_normal(self.k)])
        th, ph = np.meshgrid(np.linspace(0, math.pi, 60), np.linspace(0, 2 * math.pi, 120))
        surf = np.column_stack(
            [
                (a * np.sin(th) * np.cos(ph)).ravel(),
                (b * np.sin(th) * np.sin(ph)).ravel(),
                (c * np.cos(th)).ravel(),
            ]
        )
        dist = np.sqrt(((centres[:, None, :] - surf[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
        radii = np.maximum(dist, MIN_MEMBER_RADIUS)
        return np.column_stack([centres, radii])

    def _objective(self, theta, vol_target, ext_target):
        p = theta.reshape(self.k, 4)
        cx = np.ascontiguousarray(p[:, 0])
        cy = np.ascontiguousarray(p[:, 1])
        cz = np.ascontiguousarray(p[:, 2])
        r = np.ascontiguousarray(p[:, 3])
        J, grad, _, _ = soft_shape_objective(
            cx,
            cy,
            cz,
            r,
            self.px,
            self.py,
            self.pz,
            self.ell,
            self.cell_vol,
            self.tau,
            self.ell_vol,
            vol_target,
            _PENALTY_VOLUME,
            _PENALTY_PRODUCTS,
            self.prod_ref,
        )
        grad = grad.copy()
        # extents: +face and -face per axis, hard max over the members
        for j in range(3):
            for sgn in (1.0, -1.0):
                reach = sgn * p[:, j] + p[:, 3]
                i = int(np.argmax(reach))
                tgt = ext_target[j, 0 if sgn > 0 else 1]
                g = reach[i] / tgt - 1.0
                J += _PENALTY_EXTENT * g * g
                dg = 2.0 * _PENALTY_EXTENT * g / tgt
                grad[i, j] += sgn * dg
                grad[i, 3] += dg
        return J, grad.ravel()

    def _solve(self, theta, vol_target, ext_target, max_evaluations):
        # TNC: bounded truncated Newton in plain C, free of BLAS thread start-up costs
        lo = np.tile(np.append(-1.05 * self.semi, MIN_MEMBER_RADIUS), self.k)
        hi = np.tile(np.append(1.05 * self.semi, self.semi.max()), self.k)
        res = minimize(
            self._objective,
            np.clip(theta, lo, hi),
            args=(vol_target, ext_target),
            jac=True,
            method="TNC",
            bounds=list(zip(lo, hi, strict=True)),
            options={"maxfun": max_evaluations},
        )
        return res.x, int(res.nfev)

    def start_sheets(self, every: bool = False) -> list[tuple[float, float]]:
        """Ellipses (x, y semi-axes) in z = 0 over which the start centres are spread.

        Always the (slightly shrunk) focal ellipse; for small ``k`` (or ``every``) also two
        wider ones, because a nearly collinear start cannot reach ``b != c``.
        """
        a, b, c = self.semi
        focal = (0.9 * math.sqrt(max(a * a - c * c, 0.0)), 0.9 * math.sqrt(max(b * b - c * c, 0.0)))
        if self.k > _MULTI_START_MAX_K and not every:
            return [focal]
        return [focal, (0.5 * a, 0.5 * b), (0.7 * a, 0.7 * b)]

    def refine(self, theta: np.ndarray, targets: tuple, budgets: list[int]):
        """Run one TNC solve per budget, shifting the targets after each.

        After every solve the exact union volume is computed and the soft volume target and
        the six face targets are shifted by the remaining mismatch (measured after scaling
        to ``pi / 6``), so the penalties end up pinning the exact values.

        Parameters
        ----------
        theta : ndarray, shape (4 k,)
            Layout (cx, cy, cz, r per sphere).
        targets : tuple
            ``(vol_target, ext_target (3, 2))`` of the penalties.
        budgets : list of int
            Objective evaluations allowed in each solve.

        Returns
        -------
        tuple
            ``(theta, targets, evaluations)``.
        """
        vol_target, ext_target = targets
        ext_target = ext_target.copy()
        evaluations = 0
        for budget in budgets:
            theta, nfev = self._solve(theta, vol_target, ext_target, budget)
            evaluations += nfev
            p = theta.reshape(self.k, 4)
            vol, _, _ = union_mass_properties(p[:, :3], p[:, 3])
            scale = (TARGET_VOLUME / vol) ** (1.0 / 3.0)
            vol_target *= TARGET_VOLUME / vol
            reach = np.column_stack(
                [
                    (p[:, :3] + p[:, 3:4]).max(axis=0),
                    (p[:, 3:4] - p[:, :3]).max(axis=0),
                ]
            )
            ext_target *= self.semi[:, None] / (scale * reach)
        return theta, (vol_target, ext_target), evaluations

    def initial_targets(self) -> tuple:
        """Penalty targets before any shift: ``(pi / 6, semi-axes on both faces (3, 2))``."""
        return TARGET_VOLUME, np.column_stack([self.semi, self.semi])


def _layout_score(layout: np.ndarray, axes: np.ndarray) -> tuple[float, float, float]:
    """Score of a layout (k, 4) once scaled to ``pi / 6``: (score, extents error, symdiff).

    ``score = 3 max|extent error| + symmetric-difference fraction``; extents are the hard
    target, the shape the soft one.
    """
    c, r = layout[:, :3], layout[:, 3]
    vol, cen, _ = union_mass_properties(c, r)
    scale = (TARGET_VOLUME / vol) ** (1.0 / 3.0)
    cs = (c - cen) * scale
    rs = r * scale
    ext_err = float(np.abs(_box_extents(cs, rs) / axes - 1.0).max())
    union_col, shared = union_ellipsoid_overlap(
        np.ascontiguousarray(cs[:, 0]),
        np.ascontiguousarray(cs[:, 1]),
        np.ascontiguousarray(cs[:, 2]),
        np.ascontiguousarray(rs),
        axes[0] / 2.0,
        axes[1] / 2.0,
        axes[2] / 2.0,
        160,
    )
    ell_vol = math.pi / 6.0 * float(np.prod(axes))
    symdiff = (union_col + ell_vol - 2.0 * shared) / ell_vol
    return 3.0 * ext_err + symdiff, ext_err, symdiff


def _best_layout(axes: np.ndarray, k: int) -> tuple[np.ndarray, dict]:
    """Optimised layout (k, 4) for a shape with axis lengths ``axes`` (3,).

    Every start is optimised fully; the best by :func:`_layout_score` is kept (a member
    costs the same in every evaluation, so the few starts of a small ``k`` cost about as
    much as the one start of ``k = 12``).
    """
    opt = _LayoutOptimiser(axes / 2.0, k)
    budgets = [_FIRST_PASS_EVALUATIONS] + [_LATER_PASS_EVALUATIONS] * (_OUTER_PASSES - 1)
    best = None
    evaluations = 0
    sheets = opt.start_sheets()
    # the usual starts, then (only while the extents miss their target) further seeded
    # starts over all three sheets: some k end in a local minimum up to 3 % off the box
    wider = opt.start_sheets(every=True)
    starts = [(s, LAYOUT_SEED + 1000 * k + i) for i, s in enumerate(sheets)]
    extra = [
        (wider[j % len(wider)], LAYOUT_SEED + 1000 * k + 100 + j) for j in range(_EXTRA_STARTS)
    ]
    for i, (sheet, seed) in enumerate(starts + extra):
        if i >= len(starts) and best[3] <= EXTENTS_TARGET:
            break
        theta = opt.initial_layout(sheet, seed).ravel()
        theta, _, nfev = opt.refine(theta, opt.initial_targets(), budgets)
        evaluations += nfev
        score, ext_err, _ = _layout_score(theta.reshape(k, 4), axes)
        if best is None or score < best[0]:
            best = (score, theta, i, ext_err)
    _, theta, start, _ = best
    return theta.reshape(k, 4), {"objective_evaluations": evaluations, "start": start}


def _single_sphere() -> tuple[np.ndarray, np.ndarray]:
    """The one-member template: centre (1, 3) at 0 and radius (1,) 1/2."""
    return np.zeros((1, 3)), np.array([0.5])


def _ellipsoid_inertia(axes: np.ndarray) -> np.ndarray:
    """Principal inertia (3,) of a unit-density ellipsoid with full axis lengths ``axes``."""
    a, b, c = axes
    vol = math.pi / 6.0 * a * b * c
    return vol / 20.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64).copy()
    a.setflags(write=False)
    return a


#: Relative spread of the principal moments below which a template counts as isotropic.
ISOTROPY_TOL = 1e-12


@lru_cache(maxsize=256)
def make_template(name: str, n_spheres: int = 8) -> ClumpTemplate:
    """Clump template of a Table-2 shape built of ``n_spheres`` member spheres (cached).

    The plain sphere (``"sphere"``, or any shape with ``n_spheres = 1``) is computed; every
    gravel template with ``k >= 2`` members is read from the shipped table
    (:mod:`dem.template_data`), so the same scene is the same physics on every machine (the
    layout optimisation itself is chaotic in the last bits, see there).

    Parameters
    ----------
    name : str
        One of ``SHAPE_NAMES``.
    n_spheres : int, optional
        Number of member spheres ``k`` in [1, 64] (``"sphere"`` is always one sphere).

    Returns
    -------
    ClumpTemplate
        Template relative to ``d``; ``report`` as in :func:`build_template`, plus
        ``source`` (``"computed"`` or ``"shipped"``).
    """
    name, k = _check_request(name, n_spheres)
    if name == "sphere" or k == 1:
        t = build_template(name, k)
        t.report["source"] = "computed"
        return t
    t0 = time.perf_counter()
    rec = load_record(name, k)
    report = {
        key: tuple(value) if isinstance(value, list) else value
        for key, value in rec["report"].items()
    }
    report["optimise_seconds"] = report.pop("build_seconds", None)
    report["source"] = "shipped"
    report["build_seconds"] = time.perf_counter() - t0
    return ClumpTemplate(
        name=name,
        n_spheres=len(rec["sphere_radii"]),
        sphere_offsets=_readonly(rec["sphere_offsets"]),
        sphere_radii=_readonly(rec["sphere_radii"]),
        volume=float(rec["volume"]),
        inertia=_readonly(rec["inertia"]),
        extents=_readonly(rec["extents"]),
        volume_error=float(rec["volume_error"]),
        report=report,
    )


def _check_request(name, n_spheres) -> tuple[str, int]:
    if name not in SHAPE_AXES:
        raise ValueError(f"unknown shape {name!r}; choose one of {SHAPE_NAMES}")
    k = int(n_spheres)
    if k < 1 or k != n_spheres:
        raise ValueError(f"n_spheres must be a positive integer, got {n_spheres!r}")
    return name, k


def build_template(name: str, n_spheres: int = 8) -> ClumpTemplate:
    """Optimise the clump template of a Table-2 shape with ``n_spheres`` members (seconds).

    Used to generate the shipped table (:mod:`dem.template_rebuild`); runs use
    :func:`make_template`, which loads that table.

    Parameters
    ----------
    name : str
        One of ``SHAPE_NAMES``.
    n_spheres : int, optional
        Number of member spheres ``k >= 1`` (``"sphere"`` is always one sphere).

    Returns
    -------
    ClumpTemplate
        Template relative to ``d``. ``report`` holds: ``target_axes``, ``extents_error``
        (3,) signed relative errors and ``max_extents_error``, ``volume_error``,
        ``volume_mismatch_before_scaling`` (union volume of the optimised layout vs
        ``pi / 6`` before the final scaling), ``symdiff_fraction`` (volume of union XOR the
        ellipsoid with axes a, b, c centred at the centroid, over the ellipsoid volume; the
        column grid makes it good to about 1e-3), ``symdiff_lower_bound`` (``|1 - V / V_e|``,
        what no shape of volume ``pi / 6`` can beat),
        ``inertia_error`` (3,) and ``max_inertia_error`` (relative error of the squared radii
        of gyration ``I / V`` against that ellipsoid), ``sum_over_union`` (sum of member
        volumes over the union volume), ``min_radius``, ``offdiag_inertia`` (largest
        off-diagonal inertia over the largest moment), ``build_seconds``.
    """
    name, k = _check_request(name, n_spheres)
    t0 = time.perf_counter()
    axes = np.array(SHAPE_AXES[name], dtype=np.float64)
    info: dict = {}
    if name == "sphere" or k == 1:
        centres, radii = _single_sphere()
    else:
        layout, info = _best_layout(axes, k)
        centres, radii = layout[:, :3], layout[:, 3].copy()
    vol0, cen0, inertia0 = union_mass_properties(centres, radii)
    rot = _principal_rotation(centres - cen0, radii, inertia0)
    offsets = (centres - cen0) @ rot
    scale = (TARGET_VOLUME / vol0) ** (1.0 / 3.0)
    offsets *= scale
    radii = radii * scale
    # independent re-integration with a doubled quadrature order
    vol, cen, inertia_t = union_mass_properties(offsets, radii, n_samples=16)
    offsets -= cen
    extents = _box_extents(offsets, radii)
    union_col, shared = union_ellipsoid_overlap(
        np.ascontiguousarray(offsets[:, 0]),
        np.ascontiguousarray(offsets[:, 1]),
        np.ascontiguousarray(offsets[:, 2]),
        radii,
        axes[0] / 2.0,
        axes[1] / 2.0,
        axes[2] / 2.0,
        _REPORT_COLUMNS,
    )
    ell_vol = math.pi / 6.0 * float(np.prod(axes))
    inertia = np.diag(inertia_t).copy()
    if np.ptp(inertia) <= ISOTROPY_TOL * np.abs(inertia).max():
        # equal moments to round-off (a sphere): make them exactly equal, so the integrator
        # takes its one exact rotation for isotropic bodies (dem.integrator; 30 instead of
        # 134 ns per sphere-step) instead of the general splitting
        inertia[:] = float(np.mean(inertia))
    gyr_err = (inertia / vol) / (_ellipsoid_inertia(axes) / ell_vol) - 1.0
    ext_err = extents / axes - 1.0
    offdiag = np.abs(inertia_t - np.diag(inertia)).max() / np.abs(inertia).max()
    report = {
        "target_axes": tuple(float(v) for v in axes),
        "extents_error": tuple(float(v) for v in ext_err),
        "max_extents_error": float(np.abs(ext_err).max()),
        "volume_error": float(abs(vol / TARGET_VOLUME - 1.0)),
        "volume_mismatch_before_scaling": float(vol0 / TARGET_VOLUME - 1.0),
        "symdiff_fraction": float((union_col + ell_vol - 2.0 * shared) / ell_vol),
        "symdiff_lower_bound": float(abs(1.0 - vol / ell_vol)),
        "inertia_error": tuple(float(v) for v in gyr_err),
        "max_inertia_error": float(np.abs(gyr_err).max()),
        "sum_over_union": float((4.0 / 3.0 * math.pi * np.sum(radii**3)) / vol),
        "min_radius": float(radii.min()),
        "offdiag_inertia": float(offdiag),
        **info,
    }
    report["build_seconds"] = time.perf_counter() - t0
    return ClumpTemplate(
        name=name,
        n_spheres=int(radii.shape[0]),
        sphere_offsets=_readonly(offsets),
        sphere_radii=_readonly(radii),
        volume=float(vol),
        inertia=_readonly(inertia),
        extents=_readonly(extents),
        volume_error=report["volume_error"],
        report=report,
    )


def template_table(k_values=(3, 5, 8, 12)) -> list[dict]:
    """Quality numbers of every gravel template for each ``k`` (for the README and bench).

    Parameters
    ----------
    k_values : iterable of int
        Member-sphere counts.

    Returns
    -------
    list of dict
        One row per (shape, k) with ``shape``, ``k``, ``max_extents_error``,
        ``volume_error``, ``volume_mismatch_before_scaling``, ``symdiff_fraction``,
        ``symdiff_lower_bound``, ``max_inertia_error``, ``sum_over_union``, ``min_radius``,
        ``build_seconds``.
    """
    keys = (
        "max_extents_error",
        "volume_error",
        "volume_mismatch_before_scaling",
        "symdiff_fraction",
        "symdiff_lower_bound",
        "max_inertia_error",
        "sum_over_union",
        "min_radius",
        "build_seconds",
    )
    rows = []
    for name in SHAPE_NAMES[1:]:
        for k in k_values:
            t = make_template(name, int(k))
            rows.append({"shape": name, "k": int(k), **{key: t.report[key] for key in keys}})
    return rows
