"""In-process closed loop, run records (CSV), metrics and report-style plots of
tank-line runs (pure).
"""
