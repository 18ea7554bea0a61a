"""Time series, metrics and report-style plots of tank-line runs (pure)."""
