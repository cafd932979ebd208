"""Crowd navigation environments over one batched numpy core, its reward (Eq. 1-3) and the expert demonstrations."""
