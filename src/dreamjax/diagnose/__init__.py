"""Model diagnostics above the evaluations: plan checks, probes, turn sweeps, smoothness, dream pictures."""
