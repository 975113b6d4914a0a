"""``powerctl diagnose``: the residual loop that names, adds and scores missing model effects
(docs/diagnose.md)."""
