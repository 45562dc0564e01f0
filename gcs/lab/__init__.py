"""The lab: benchmarks, evaluations, model training and the posture data sets.

Nothing in the live station imports this package; the `gcs bench`, `gcs eval` and `gcs train` commands
load it on demand. Training needs the `train` extra (torch)."""
