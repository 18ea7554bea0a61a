"""Tanks-in-series plant model (pure) and the plant node."""
