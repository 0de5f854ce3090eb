"""Benchmarks that need the simulator: its own speed, the mapping store on a known camera, the soak."""
