"""Runs: the DEM-only and coupled drivers, checkpoints, the run folder and its marker, progress
output and the command line.
"""
