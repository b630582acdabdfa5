"""Linters as tests (as ros2/examples do with ament_flake8): flake8 over every Python file of the
package, with the settings in setup.cfg."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_flake8_is_clean():
    r = subprocess.run([sys.executable, '-m', 'flake8', 'fastmap_ros', 'msg_adapters', 'test',
                        'benchmarks', 'bags', 'scripts', 'setup.py'], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, f'flake8 found problems:\n{r.stdout}{r.stderr}'
