"""Numba discrete-element method for spheres and rigid clumps of spheres.

Kernels are plain ``@njit`` functions on flat arrays (structure of arrays); the Python
classes in :mod:`dem.simulation` own allocation and call them. This package never imports
:mod:`coupling` so it can be used on its own.
"""
