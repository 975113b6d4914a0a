"""Longitudinal vehicle model (Falai et al. 2022, eq. 4–18 with grade), its parameters, and the
runtime range estimator. Plain-float code, safe for the 10 ms loop; nothing here imports numpy or
``sim_harness``."""
