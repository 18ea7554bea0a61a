"""Scenario files, scenario player and the supervisor node (active structure, TPM,
disturbances).
"""
