"""Benchmarks (not tests): ``python -m bench.<name>``; each module exposes ``main() -> dict``."""
