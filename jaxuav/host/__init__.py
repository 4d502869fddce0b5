"""The host layer: what runs around the compiled programs. `session` (one run's lifecycle in
its run directory: `run`, `run_training`), `compiled` (compiled chunks and the cache that shares
them), `interrupt` (signals), `report` (metrics rows, progress, summary) and `learning_curve`.
The library never imports it."""
