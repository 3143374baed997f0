"""The fluid's action on the particles: drag laws, void fraction and its kernel map, resolved
forcing, quiescent water, wall factor, the coupling stability checks.
"""
