"""Figures (optional extra ``plot``): matplotlib is imported lazily, inside the functions that draw."""
