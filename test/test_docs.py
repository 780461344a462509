"""The README is the user's door: its parameter reference must match the code."""
from pathlib import Path

from friction_control.sim.parameters import SPECS, readme_with_table

ROOT = Path(__file__).resolve().parents[1]


def test_readme_parameter_table_is_current():
    """Regenerate with ``python -m friction_control.sim.parameters --update-readme``."""
    readme = (ROOT / 'README.md').read_text()
    assert readme_with_table(readme) == readme


def test_every_parameter_is_documented():
    readme = (ROOT / 'README.md').read_text()
    missing = [s.name for section in SPECS.values() for s in section
               if f'`{s.name}`' not in readme]
    assert not missing, f'parameters missing from README: {missing}'


def test_every_scenario_file_is_listed_and_commented():
    readme = (ROOT / 'README.md').read_text()
    for path in sorted((ROOT / 'config').glob('*.yaml')):
        assert f'`{path.name}`' in readme, f'{path.name} not in README'
        first = path.read_text().splitlines()[0]
        assert first.startswith('#'), f'{path.name} must begin with a comment saying what it shows'
