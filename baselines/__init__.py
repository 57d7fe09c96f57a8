"""Baseline studies and reference controllers."""
