"""Offline vehicle tools: trip loading, data-quality checks, identification (Falai et al. 2022,
§2.4.2), simulation and validation metrics (Tables 12–14), the global battery→vehicle model, the
margin rule."""
