"""Post-processing from run files only: metrics, figures, ParaView export and the run report."""
