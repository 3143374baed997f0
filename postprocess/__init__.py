"""Post-processing from run files only: metrics, figures, ParaView export and the run report.

Modules: :mod:`~postprocess.runfile` (read ``particles.h5``), :mod:`~postprocess.geometry`
(channel, block and the paper's windows scaled to it), :mod:`~postprocess.concentration`
(solid volume concentration profiles, moving-layer porosity), :mod:`~postprocess.surface`
(surface profile, angle of repose, runout tip, time to rest), :mod:`~postprocess.sorting`
(surface size distribution, d_m, dz/dx of tracked groups), :mod:`~postprocess.figures`,
:mod:`~postprocess.report` and :mod:`~postprocess.cli` (``gravelfoam post DIR [DIR2]``).
This package never imports ``coupling``, and of ``dem`` only :mod:`dem.h5check` (the
checks of a run file before it is read: h5py and the standard library, no Numba).
"""
