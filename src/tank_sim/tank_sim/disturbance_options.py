"""The disturbance options shared by scripts/simulate.py and scripts/run_system.py.

``--unmeasured`` (every plug reaches the plant alone), ``--noise-m SIGMA --seed S`` (level
measurement noise, tank_plant.model.LevelNoise) and ``--model-area-m2 A`` (the area the
controllers tune and model with; the plant keeps its own). Each overrides the scenario
file's own value (tank_plant.scenario.Scenario.with_options).
"""
from __future__ import annotations

import argparse

from tank_plant.scenario import Scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group('disturbances the controllers do not see')
    group.add_argument('--unmeasured', action='store_true',
                       help='every plug (flow_max event) reaches the plant only: the '
                            'controllers see it through the levels and valve feedback')
    group.add_argument('--noise-m', type=float, default=None, metavar='SIGMA',
                       help="level measurement noise sigma [m] (default: the scenario's, "
                            'else 0)')
    group.add_argument('--seed', type=int, default=None,
                       help="seed of the measurement noise (default: the scenario's, else 0)")
    group.add_argument('--model-area-m2', type=float, default=None, metavar='A',
                       help='tank area the controllers tune and model with [m^2] (default: '
                            "the scenario's, else the plant's; the report tuned with 55.2655)")


def apply(args: argparse.Namespace, scenario: Scenario) -> Scenario:
    """The scenario with the options given (ScenarioError if a value is refused)."""
    return scenario.with_options(args.unmeasured, args.noise_m, args.seed, args.model_area_m2)


def describe(scenario: Scenario) -> str:
    """A short note of what the controllers do not see ('' for the report's case)."""
    notes = []
    if scenario.has_unmeasured:
        notes.append('unmeasured disturbances')
    if scenario.noise_m:
        notes.append(f'level noise {scenario.noise_m:g} m (seed {scenario.seed})')
    if scenario.model_area_m2 is not None:
        notes.append(f'model area {scenario.model_area_m2:g} m2')
    return ', '.join(notes)
