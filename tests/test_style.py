"""Style gate: flake8 at ament_flake8's line length (99) over the project's Python."""
from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parent.parent


def test_flake8_clean():
    result = subprocess.run([sys.executable, '-m', 'flake8', '--max-line-length', '99',
                             'src', 'scripts', 'tests'], cwd=ROOT, capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stdout + result.stderr
