"""Training samples from recordings: shared feature builders (features), scene-description labels
(describe), the per-recording index cache (index) and the torch dataset + clip sampler (dataset).

`dataset` imports torch; the other modules do not (the index workers and the planner stay light)."""
