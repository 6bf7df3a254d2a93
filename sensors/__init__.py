"""Drivers for a real site's sensors: cameras, calibration, motion capture, the FPV stream.

The tools read the world only through ``world.observation.ObservationSource``; on a real site that source is
assembled from the drivers here (the simulated arena in ``sim/`` is the other implementation). Nothing here
imports ``sim``.
"""
