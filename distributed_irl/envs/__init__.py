"""Crowd navigation environments over one batched numpy core."""
