"""Evaluation of trained policies against the ground truth, and the report of the paper's figures."""
