"""The paper's Table 2: names and axis lengths of the particle shapes.

Kept apart from :mod:`dem.shapes` (which compiles Numba kernels and imports scipy) so that
scene validation can list the known shapes without importing either.
"""

SHAPE_NAMES: tuple[str, ...] = ("sphere", "gravel1", "gravel2", "gravel3", "gravel4")
"""Shape names in the order of the paper's Table 2."""

SHAPE_AXES: dict[str, tuple[float, float, float]] = {
    "sphere": (1.0, 1.0, 1.0),
    "gravel1": (1.26, 0.98, 0.88),
    "gravel2": (1.29, 1.06, 0.81),
    "gravel3": (1.49, 0.89, 0.76),
    "gravel4": (1.36, 0.99, 0.78),
}
"""Axis lengths (a, b, c) relative to the volume-equivalent diameter (Table 2)."""
