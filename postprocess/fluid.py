"""Fluid fields of a coupled run: free surface, centre-plane velocity and void fraction.

A coupled run keeps its OpenFOAM case in ``<run>/fluid`` with an empty ``case.foam``
(:data:`FLUID_CASE`), the file ParaView opens beside the particles' ``vtk/particles.pvd``
(both in the DEM's frame). This module reads that case with pyvista's OpenFOAM reader (VTK's
``vtkOpenFOAMReader``, the reader ParaView uses; no field parser of our own) and draws one
figure, :data:`FIGURE_NAME`: a row per snapshot (the written times nearest
:data:`SNAPSHOT_TIMES` and the last one, :func:`snapshot_times`), three panels per row, all in
the centre plane ``y = (y_min + y_max) / 2`` of the mesh (the layer of cells whose centres are
nearest to it):

1. ``alpha.water`` with its 0.5 contour (the free surface) and the particles (member spheres,
   side view, from ``particles.h5`` or ``vtk/particles.pvd``: :class:`PvdParticles`) of the
   nearest particle frame;
2. the velocity magnitude ``|U|`` with arrows of ``(U_x, U_z)``;
3. the fluid volume fraction ``alphac`` that demInterFoam writes
   (``eps = max(1 - alphaSolid, epsMin)``, ``couplingFields.H``); at a time without it (the
   start folder) ``1 - alphaSolid``, and the panel title says so.

Only the internal mesh and these fields are read, one time at a time (the paper's channel at
0.01 m is 2.4e7 cells: several GB per time). Messages of the VTK reader are collected, not
printed, and returned with the figure so that the caller can report them.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
from matplotlib.tri import Triangulation  # noqa: E402

from dem.atomic_write import replace_atomically  # noqa: E402

__all__ = [
    "FIGURE_NAME",
    "FLUID_CASE",
    "SNAPSHOT_TIMES",
    "VOID_FRACTION",
    "FluidCaseError",
    "PlaneFields",
    "PvdParticles",
    "ReaderLog",
    "draw_fluid_figure",
    "find_fluid_case",
    "open_case",
    "read_plane",
    "snapshot_times",
    "write_fluid_figure",
]

#: The fluid case of a run folder, relative to it (written by the coupled driver).
FLUID_CASE = Path("fluid") / "case.foam"
#: File name of the figure.
FIGURE_NAME = "fluid_fields.png"
#: The paper's snapshot times, s (the last written time is always added).
SNAPSHOT_TIMES = (0.0, 0.5, 1.0, 2.0)
#: demInterFoam's fluid volume fraction field (``couplingFields.H``).
VOID_FRACTION = "alphac"
#: Fields read from each time folder.
FIELDS = ("alpha.water", "U", VOID_FRACTION, "alphaSolid")
#: Most arrows along x in a velocity panel.
MAX_ARROWS = 20
_DPI = 90


class FluidCaseError(ValueError):
    """A fluid case that cannot be read (missing, no time folder, no mesh, no field)."""


@dataclass
class PlaneFields:
    """The fields of one time in the centre plane ``y = y``.

    Attributes
    ----------
    time : float
        Time of the folder, s.
    y : float
        Position of the plane, m.
    triangulation : matplotlib.tri.Triangulation
        The plane's cut cells in (x, z), m, split into triangles (cell data per triangle).
    alpha_points : ndarray, shape (P,)
        ``alpha.water`` at the triangulation's points (VTK's cell-to-point average).
    speed : ndarray, shape (T,)
        ``|U|`` of the cell each triangle comes from, m/s.
    eps : ndarray, shape (T,) or None
        Fluid volume fraction of those cells; ``None`` when neither ``alphac`` nor
        ``alphaSolid`` is in the folder.
    eps_name : str
        ``"alphac"`` or ``"1 - alphaSolid"`` (what ``eps`` is).
    arrow_xz : ndarray, shape (A, 2)
        Cell centres of the arrows, m.
    arrow_u : ndarray, shape (A, 2)
        ``(U_x, U_z)`` there, m/s.
    bounds : tuple of float, shape (6,)
        The mesh's ``(x_min, x_max, y_min, y_max, z_min, z_max)``, m.
    """

    time: float
    y: float
    triangulation: Triangulation
    alpha_points: np.ndarray
    speed: np.ndarray
    eps: np.ndarray | None
    eps_name: str
    arrow_xz: np.ndarray
    arrow_u: np.ndarray
    bounds: tuple[float, ...]


@dataclass
class ReaderLog:
    """What VTK's OpenFOAM reader reported: ``"KIND: message"`` lines, in order."""

    messages: list[str] = field(default_factory=list)

    @contextmanager
    def catch(self):
        """A context that adds the VTK errors and warnings raised inside it."""
        import pyvista as pv

        catcher = pv.VtkErrorCatcher(raise_errors=False, send_to_logging=False)
        try:
            with catcher:
                yield self
        finally:
            self.messages.extend(f"{e.kind}: {e.alert}" for e in catcher.events)


def find_fluid_case(run_dir) -> Path | None:
    """The ``case.foam`` of a run folder's fluid case, or ``None`` for a run without fluid."""
    path = Path(run_dir) / FLUID_CASE
    if path.is_file() and (path.parent / "constant" / "polyMesh").is_dir():
        return path
    return None


def snapshot_times(available, targets=SNAPSHOT_TIMES) -> list[float]:
    """The written times nearest each target, and the last one; sorted, without repeats.

    Parameters
    ----------
    available : sequence of float
        Written times, s.
    targets : sequence of float
        Wanted times, s.

    Returns
    -------
    list of float
    """
    t = np.sort(np.asarray(available, dtype=np.float64))
    if t.size == 0:
        return []
    picked = {float(t[int(np.argmin(np.abs(t - x)))]) for x in targets}
    picked.add(float(t[-1]))
    return sorted(picked)


def open_case(case_foam, log: ReaderLog | None = None):
    """pyvista's OpenFOAM reader on ``case_foam``: internal mesh, :data:`FIELDS`, all times.

    Parameters
    ----------
    case_foam : str or Path
        The case's ``case.foam`` (or any file in the case folder ending in ``.foam``).
    log : ReaderLog, optional
        Receives the reader's errors and warnings.

    Returns
    -------
    pyvista.OpenFOAMReader

    Raises
    ------
    FluidCaseError
        If the file is missing or the case has no time folder.
    """
    import pyvista as pv

    path = Path(case_foam)
    if not path.is_file():
        raise FluidCaseError(f"{path}: no such file")
    log = ReaderLog() if log is None else log
    with log.catch():
        reader = pv.OpenFOAMReader(str(path))
        reader.skip_zero_time = False
        reader.disable_all_patch_arrays()
        reader.enable_patch_array("internalMesh")
        reader.disable_all_cell_arrays()
        for name in FIELDS:
            if name in reader.cell_array_names:
                reader.enable_cell_array(name)
        times = list(reader.time_values)
    if not times:
        raise FluidCaseError(f"{path.parent}: no time folder")
    return reader


def _internal_mesh(reader, time, log):
    with log.catch():
        reader.set_active_time_value(time)
        blocks = reader.read()
    mesh = blocks["internalMesh"] if "internalMesh" in blocks.keys() else None
    if mesh is None or mesh.n_cells == 0:
        raise FluidCaseError(f"{reader.path}: no internal mesh at t = {time:g} s")
    for name in ("alpha.water", "U"):
        if name not in mesh.cell_data:
            raise FluidCaseError(f"{reader.path}: no field {name} at t = {time:g} s")
    return mesh


def read_plane(reader, time, log: ReaderLog | None = None) -> PlaneFields:
    """The fields of one written time in the mesh's centre plane (see the module notes).

    Parameters
    ----------
    reader : pyvista.OpenFOAMReader
        From :func:`open_case`.
    time : float
        A written time, s (one of ``reader.time_values``).
    log : ReaderLog, optional
        Receives the reader's errors and warnings.

    Returns
    -------
    PlaneFields
    """
    log = ReaderLog() if log is None else log
    mesh = _internal_mesh(reader, time, log)
    bounds = tuple(float(b) for b in mesh.bounds)
    centres = np.asarray(mesh.cell_centers().points, dtype=np.float64)
    y_mid = 0.5 * (bounds[2] + bounds[3])
    y_plane = float(centres[int(np.argmin(np.abs(centres[:, 1] - y_mid))), 1])
    origin = (0.5 * (bounds[0] + bounds[1]), y_plane, 0.5 * (bounds[4] + bounds[5]))
    polygons = mesh.slice(normal=(0.0, 1.0, 0.0), origin=origin)  # one per cut cell
    if polygons.n_cells == 0:
        raise FluidCaseError(f"{reader.path}: no cell at y = {y_plane:g} m, t = {time:g} s")
    xz = np.asarray(polygons.cell_centers().points, dtype=np.float64)[:, [0, 2]]
    u = np.asarray(polygons.cell_data["U"], dtype=np.float64)[:, [0, 2]]
    cut = polygons.triangulate()
    faces = np.asarray(cut.faces).reshape(-1, 4)[:, 1:]
    pts = np.asarray(cut.points, dtype=np.float64)
    tri = Triangulation(pts[:, 0], pts[:, 2], faces)
    u_tri = np.asarray(cut.cell_data["U"], dtype=np.float64)
    if VOID_FRACTION in cut.cell_data:
        eps, eps_name = np.asarray(cut.cell_data[VOID_FRACTION], dtype=np.float64), VOID_FRACTION
    elif "alphaSolid" in cut.cell_data:
        eps = 1.0 - np.asarray(cut.cell_data["alphaSolid"], dtype=np.float64)
        eps_name = "1 - alphaSolid"
    else:
        eps, eps_name = None, VOID_FRACTION
    keep = _arrow_subset(xz)
    return PlaneFields(
        time=float(time),
        y=y_plane,
        triangulation=tri,
        alpha_points=np.asarray(cut.point_data["alpha.water"], dtype=np.float64),
        speed=np.linalg.norm(u_tri, axis=1),
        eps=eps,
        eps_name=eps_name,
        arrow_xz=xz[keep],
        arrow_u=u[keep],
        bounds=bounds,
    )


def _arrow_subset(xz):
    """Every k-th cell along x and z (k: at most :data:`MAX_ARROWS` along x), bool (n,)."""
    if xz.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    ix = np.unique(xz[:, 0].round(12), return_inverse=True)[1]
    iz = np.unique(xz[:, 1].round(12), return_inverse=True)[1]
    k = max(1, math.ceil((ix.max() + 1) / MAX_ARROWS))
    return (ix % k == 0) & (iz % k == 0)


@dataclass(frozen=True)
class PvdSpheres:
    """Member spheres of one ``.vtp`` frame: ``centres`` (M, 3), m; ``radii`` (M,), m."""

    centres: np.ndarray
    radii: np.ndarray


class PvdParticles:
    """The member spheres of a particles ``.pvd`` series (``dem.output.export_paraview``).

    Parameters
    ----------
    pvd : str or Path
        The collection file (``<run>/vtk/particles.pvd``).
    log : ReaderLog, optional
        Receives the VTK readers' errors and warnings.

    Attributes
    ----------
    time : ndarray, shape (T,)
        Frame times, s.
    """

    def __init__(self, pvd, log: ReaderLog | None = None):
        import pyvista as pv

        self.path = Path(pvd)
        if not self.path.is_file():
            raise FileNotFoundError(f"particle collection {self.path} not found")
        self._log = ReaderLog() if log is None else log
        with self._log.catch():
            self._reader = pv.get_reader(str(self.path))
            self.time = np.asarray(self._reader.time_values, dtype=np.float64)

    @property
    def n_frames(self):
        """Number of frames T."""
        return self.time.shape[0]

    def member_spheres(self, i):
        """The spheres of frame ``i``: :class:`PvdSpheres` (points and their ``radius``)."""
        with self._log.catch():
            self._reader.set_active_time_value(float(self.time[i]))
            blocks = self._reader.read()
        parts = [b for b in blocks if b is not None and b.n_points]
        if not parts:
            return PvdSpheres(np.zeros((0, 3)), np.zeros(0))
        return PvdSpheres(
            np.concatenate([np.asarray(b.points, dtype=np.float64) for b in parts]),
            np.concatenate([np.asarray(b.point_data["radius"], dtype=np.float64) for b in parts]),
        )


def _arrow_spacing(xz):
    """Smallest distance between distinct arrow x positions (or the x span), m."""
    x = np.unique(xz[:, 0].round(12))
    if x.size > 1:
        return float(np.diff(x).min())
    return float(np.ptp(xz[:, 1])) or 1.0


def _particles_at(particles, time):
    """Time, member sphere centres (x, z) and radii of the particle frame nearest ``time``."""
    if particles is None or len(particles.time) == 0:
        return None
    i = int(np.argmin(np.abs(np.asarray(particles.time) - time)))
    sph = particles.member_spheres(i)
    return float(particles.time[i]), np.asarray(sph.centres)[:, [0, 2]], np.asarray(sph.radii)


def draw_fluid_figure(case_foam, particles=None, targets=SNAPSHOT_TIMES, log=None):
    """The figure of a fluid case (see the module notes); the caller closes it.

    Parameters
    ----------
    case_foam : str or Path
        The case's ``case.foam``.
    particles : object, optional
        The run's particles, drawn in the free-surface panels: anything with ``time``
        (T,), s, and ``member_spheres(i)`` giving ``centres`` (M, 3) and ``radii`` (M,), m
        (:class:`postprocess.runfile.RunFile`, :class:`PvdParticles`).
    targets : sequence of float
        Snapshot times, s (the nearest written times and the last one are drawn).
    log : ReaderLog, optional
        Receives the reader's errors and warnings.

    Returns
    -------
    matplotlib.figure.Figure
    """
    log = ReaderLog() if log is None else log
    reader = open_case(case_foam, log)
    planes = [read_plane(reader, t, log) for t in snapshot_times(reader.time_values, targets)]
    b = planes[0].bounds
    lx, lz = b[1] - b[0], b[5] - b[4]
    panel_w = 3.3
    panel_h = min(max(panel_w * lz / lx, 1.3), 4.0)
    fig, axes = plt.subplots(
        len(planes),
        3,
        figsize=(3 * panel_w + 0.8, len(planes) * (panel_h + 0.45) + 1.5),
        squeeze=False,
        layout="constrained",
        sharex=True,
        sharey=True,
    )
    u_max = max(float(p.speed.max()) for p in planes) or 1.0
    eps_all = [p.eps for p in planes if p.eps is not None]
    eps_lo = min(float(e.min()) for e in eps_all) if eps_all else 0.0
    eps_lo = min(eps_lo, 0.99)
    images = [None, None, None]
    for row, p in zip(axes, planes, strict=True):
        ax_a, ax_u, ax_e = row
        images[0] = ax_a.tripcolor(
            p.triangulation, p.alpha_points, shading="gouraud", cmap="Blues", vmin=0, vmax=1
        )
        if p.alpha_points.min() < 0.5 < p.alpha_points.max():
            ax_a.tricontour(p.triangulation, p.alpha_points, levels=[0.5], colors="k")
        sph = _particles_at(particles, p.time)
        t_part = ""
        if sph is not None:
            t_p, xz, r = sph
            ax_a.add_collection(
                EllipseCollection(
                    2 * r,
                    2 * r,
                    np.zeros_like(r),
                    units="xy",
                    offsets=xz,
                    offset_transform=ax_a.transData,
                    facecolors="tab:brown",
                    edgecolors="k",
                    linewidths=0.3,
                )
            )
            t_part = f", particles {t_p:.3g} s"
        ax_a.set_title(f"t = {p.time:.3g} s: free surface{t_part}", fontsize=8)
        images[1] = ax_u.tripcolor(
            p.triangulation, facecolors=p.speed, cmap="viridis", vmin=0, vmax=u_max
        )
        if p.arrow_xz.shape[0]:
            ax_u.quiver(
                p.arrow_xz[:, 0],
                p.arrow_xz[:, 1],
                p.arrow_u[:, 0],
                p.arrow_u[:, 1],
                color="w",
                angles="xy",
                scale_units="xy",
                scale=u_max / _arrow_spacing(p.arrow_xz),  # |U| = u_max: one arrow spacing
                width=0.004,
            )
        ax_u.set_title(f"t = {p.time:.3g} s: velocity, y = {p.y:.3g} m", fontsize=8)
        if p.eps is not None:
            images[2] = ax_e.tripcolor(
                p.triangulation, facecolors=p.eps, cmap="cividis", vmin=eps_lo, vmax=1.0
            )
            ax_e.set_title(f"t = {p.time:.3g} s: {p.eps_name}", fontsize=8)
        else:
            ax_e.set_title(f"t = {p.time:.3g} s: no {VOID_FRACTION} written", fontsize=8)
        for ax in row:
            ax.set_xlim(b[0], b[1])
            ax.set_ylim(b[4], b[5])
            ax.set_aspect("equal")
            ax.tick_params(labelsize=7)
        ax_a.set_ylabel("z (m)", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("x (m)", fontsize=8)
    labels = (
        "alpha.water (-), black: 0.5 (free surface)",
        "|U| (m/s), arrows (U_x, U_z)",
        f"fluid volume fraction {VOID_FRACTION} (-)",
    )
    for j, (image, label) in enumerate(zip(images, labels, strict=True)):
        if image is not None:
            bar = fig.colorbar(image, ax=axes[:, j], location="bottom", shrink=0.9, aspect=30)
            bar.set_label(label, fontsize=8)
            bar.ax.xaxis.set_major_locator(MaxNLocator(5))
            bar.ax.tick_params(labelsize=7)
    fig.suptitle(f"fluid fields in the centre plane: {Path(case_foam).parent}", fontsize=9)
    return fig


def write_fluid_figure(case_foam, out_dir, particles=None, targets=SNAPSHOT_TIMES):
    """Draw the figure of ``case_foam`` into ``out_dir/FIGURE_NAME`` (atomically).

    Parameters
    ----------
    case_foam : str or Path
        The case's ``case.foam`` (:func:`find_fluid_case`).
    out_dir : str or Path
        Existing folder.
    particles : object, optional
        As for :func:`draw_fluid_figure`.
    targets : sequence of float
        Snapshot times, s.

    Returns
    -------
    tuple of (str, list of str)
        The file name written and the reader's messages (``"KIND: text"``; empty when the
        case read cleanly).
    """
    log = ReaderLog()
    fig = draw_fluid_figure(case_foam, particles, targets, log)
    path = Path(out_dir) / FIGURE_NAME
    try:
        replace_atomically(path, lambda tmp: fig.savefig(tmp, dpi=_DPI), ".png")
    finally:
        plt.close(fig)
    return path.name, list(log.messages)
