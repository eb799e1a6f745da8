"""avplug-bench: per-component benchmarks and the rollout harness (see cli.py)."""
