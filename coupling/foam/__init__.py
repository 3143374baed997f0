"""OpenFOAM: installation and the solver build, case writing from templates, field I/O, the fluid-
only runner, the solver process and the file exchange with it.
"""
