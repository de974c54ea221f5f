"""Benchmarks of trms-sim: the 1 kHz budget and the cost of every layer.

The entry point is ``python -m benchmarks.run`` (``make bench``; ``--quick`` for CI). It writes
``benchmarks/results.json`` and the generated blocks of ``docs/performance.md``.
``benchmarks.bench_sweep`` (Dask sweep throughput) is a separate benchmark.
"""
