"""The README's parameter table names every parameter of the node (fastmap_ros/settings.py)."""
import re
from pathlib import Path

from fastmap_ros import settings

README = Path(__file__).resolve().parent.parent / 'README.md'


def test_every_setting_is_in_the_readme_parameter_table():
    text = README.read_text()
    table = text[text.index('### Parameters'):]
    table = table[:table.index('\n### ')]
    rows = [line for line in table.splitlines() if line.startswith('| `')]
    named = {name for row in rows for name in re.findall(r'`(\w+)`', row.split('|')[1])}
    missing = [s.name for s in settings.SETTINGS if s.name not in named]
    assert not missing, f'README parameter table lacks {missing}'
    assert 'layer_names' in named
