"""Allocators that learn or search: DTPPO and its baselines, the paper's experiments."""
