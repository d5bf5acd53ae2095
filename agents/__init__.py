"""Allocators that learn or search (filled by later issues)."""
