"""Benchmarks (`datafactory bench`). Speed is measured here, never asserted by tests."""
