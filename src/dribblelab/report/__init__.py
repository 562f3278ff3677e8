"""Reporting: metrics (pure), the paper's tables and plots, learning curves."""
