"""Hyperparameter sweeps on Ray Tune: the sweep file and its checks (`config`, no ray), the trials (`tune`)."""
