"""Benchmarks: ``python -m crushfx.bench ...`` (see __main__.py); figures go in BENCHMARKS.md."""
