"""The coupling of the DEM with OpenFOAM, in four subpackages of one concern each.

* :mod:`coupling.scene`: the scene schema and what is built from it before any computing.
* :mod:`coupling.foam`: OpenFOAM (installation, cases, fields, the solver and the exchange).
* :mod:`coupling.physics`: the fluid's forces on the particles and the coupling checks.
* :mod:`coupling.runs`: the run drivers, checkpoints, the run folder and the command line.
"""
