"""Evaluation: the paper's protocol, its metrics and its tables."""
