"""Benchmarks (bench.run) and accuracy sweeps (bench.drive_optimality)."""

import tuner  # noqa: F401  first, so that its BLAS thread setting applies as in the service
