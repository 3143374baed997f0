"""Post-processing from run files only: metrics, figures, ParaView export and the run report.

Modules: :mod:`~postprocess.runfile` (``particles.h5`` held open, bodies as member spheres),
:mod:`~postprocess.geometry` (channel, block and the paper's windows scaled to it),
:mod:`~postprocess.concentration` (solid volume concentration profiles, moving-layer
porosity), :mod:`~postprocess.surface` (surface profile, angle of repose, runout tip, time to
rest), :mod:`~postprocess.sorting` (surface size distribution, d_m, dz/dx of tracked groups),
:mod:`~postprocess.figures`, :mod:`~postprocess.report` and :mod:`~postprocess.cli`
(``gravelfoam post DIR [DIR2]``).
This package never imports the DEM engine (no Numba) nor the fluid side: of ``dem`` only
:mod:`dem.particle_file` (the run file's layout and reader, with the checked opening of
:mod:`dem.h5check` it uses), :mod:`dem.rest`, :mod:`dem.material` and :mod:`dem.atomic_write`;
of ``coupling`` only :mod:`coupling.scene.schema`, through which the run's resolved scene is
read (with the NumPy-only :mod:`coupling.physics.drag` whose law names it checks); all NumPy,
h5py and the standard library.
"""
