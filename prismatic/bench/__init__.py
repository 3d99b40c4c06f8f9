"""Benchmarks of inference, the data pipeline and the training step (the measuring behind ``scripts/bench_*.py``)."""
