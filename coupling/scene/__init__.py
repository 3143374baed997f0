"""The scene: its schema (TOML parsed into frozen dataclasses), what is built from it before any
computing (bodies, time step, run-size estimate) and the TOML writer.
"""
