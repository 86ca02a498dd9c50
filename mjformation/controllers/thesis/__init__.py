"""The thesis-faithful variants: each controller exactly as the thesis wrote it (its plant,
weights, time base and pre-run), kept apart so the core controllers stay general."""
