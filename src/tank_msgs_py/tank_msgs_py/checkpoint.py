"""A node's state on disk, so that a restarted node continues where it stopped (pure).

A DCS controller restarts from its last saved state (a "hot restart"); here a node given a
``state_file`` writes its state after every sample and, when it starts and finds the file,
continues from it. The write is atomic (a temporary file renamed over the old one), so a node
killed mid-write leaves the previous state, never half a file. JSON keeps it readable; inf
and nan are written as Infinity and NaN (Python's json reads them back).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Optional


def save(path, state: dict) -> None:
    path = Path(path)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    tmp.write_text(json.dumps(state))
    os.replace(tmp, path)


def load(path) -> Optional[dict]:
    """The saved state, None if there is none; ValueError if the file is not a state."""
    if not path:
        return None
    path = Path(path)
    if not path.is_file():
        return None
    try:
        state = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f'{path}: not a saved state: {exc}') from None
    if not isinstance(state, dict):
        raise ValueError(f'{path}: not a saved state')
    return state
