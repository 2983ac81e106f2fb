"""The ament linters' rules as tests: flake8 at 99 columns and pep257 docstrings."""

import os

from ament_flake8.main import main_with_errors as flake8_main
from ament_pep257.main import main as pep257_main
import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
PATHS = [os.path.join(ROOT, name)
         for name in ('ssl_omni_control', 'ssl_omni_sim', 'msg_adapters', 'test', 'bench',
                      'setup.py')
         if os.path.exists(os.path.join(ROOT, name))]


@pytest.mark.linter
def test_flake8():
    """The code passes ament_flake8 (its configuration: 99 columns, google import order)."""
    code, errors = flake8_main(argv=PATHS)
    assert code == 0, f'flake8 found {len(errors)} problems:\n' + '\n'.join(errors)


@pytest.mark.linter
def test_pep257(capsys):
    """Docstrings pass ament_pep257 (the ament convention)."""
    code = pep257_main(argv=PATHS)
    assert code == 0, 'pep257 found problems:\n' + capsys.readouterr().out
