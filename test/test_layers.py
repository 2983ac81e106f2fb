"""
The layering of the packages, as the README's "Layout" draws it, checked by import-linter.

The contracts are in ``.importlinter`` at the top of the repository: each layer imports only
from the layers below it, and no ROS below the ROS layers. Each test runs ``lint-imports``
on a tree: the repository as it is (the contracts hold), and a copy with one import added
that breaks a contract (the check sees it: it can fail).
"""

import os
import shutil
import subprocess
import sys

import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
PACKAGES = ('msg_adapters', 'ssl_omni_control', 'ssl_omni_sim')
LINT_IMPORTS = os.path.join(os.path.dirname(sys.executable), 'lint-imports')


def lint_imports(tree: str) -> subprocess.CompletedProcess:
    """Run lint-imports on the packages under ``tree`` with the repository's contracts."""
    environment = dict(os.environ, PYTHONPATH=tree)
    return subprocess.run([LINT_IMPORTS, '--no-cache', '--no-logo',
                           os.path.join(ROOT, '.importlinter')],
                          cwd=tree, env=environment, capture_output=True, text=True,
                          timeout=120)


def copy_of_the_packages(tmp_path) -> str:
    """Return a directory holding a copy of the three packages (sources only)."""
    for package in PACKAGES:
        shutil.copytree(os.path.join(ROOT, package), tmp_path / package,
                        ignore=shutil.ignore_patterns('__pycache__'))
    return str(tmp_path)


def add_import(tree: str, module: str, statement: str) -> None:
    """Append ``statement`` to ``module`` (a dotted name) in ``tree``."""
    with open(os.path.join(tree, *module.split('.')) + '.py', 'a', encoding='utf-8') as file:
        file.write(f'\n{statement}\n')


def test_the_contracts_hold():
    """The repository keeps both contracts: layers, and no ROS below the ROS layers."""
    result = lint_imports(os.path.abspath(ROOT))
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Contracts: 2 kept, 0 broken.' in result.stdout


@pytest.mark.parametrize('module,statement,message', [
    ('ssl_omni_control.model.kinematics', 'from ssl_omni_sim.cli import main  # noqa',
     'ssl_omni_control.model is not allowed to import ssl_omni_sim.cli'),
    ('ssl_omni_control.control.loop', 'import ssl_omni_sim.plant.omni_plant  # noqa',
     'ssl_omni_control.control is not allowed to import ssl_omni_sim.plant'),
    ('ssl_omni_sim.plant.schema', 'import ssl_omni_control.ros.parameters  # noqa',
     'ssl_omni_sim.plant is not allowed to import ssl_omni_control.ros'),
    ('ssl_omni_sim.studies.report', 'import rclpy  # noqa',
     'ssl_omni_sim.studies is not allowed to import rclpy'),
])
def test_an_import_against_the_layers_breaks_a_contract(tmp_path, module, statement, message):
    """One upward (or sideways, or ROS) import in a copy of the tree: lint-imports fails."""
    tree = copy_of_the_packages(tmp_path)
    assert lint_imports(tree).returncode == 0, 'the copy must hold before the change'
    add_import(tree, module, statement)
    result = lint_imports(tree)
    assert result.returncode != 0
    assert message in ' '.join(result.stdout.split()), result.stdout


#: The layers, as README's "Layout" names them.
LAYERS = ('ssl_omni_sim.cli', 'ssl_omni_sim.ros', 'ssl_omni_sim.studies', 'ssl_omni_sim.batch',
          'ssl_omni_sim.plant', 'ssl_omni_sim.grsim', 'ssl_omni_control.ros',
          'ssl_omni_control.control', 'ssl_omni_control.model', 'msg_adapters')


def readme_arrows() -> set:
    """Return the (importer, imported) layer pairs the README's arrows block draws."""
    with open(os.path.join(ROOT, 'README.md'), encoding='utf-8') as file:
        text = file.read()
    block = text.split('<!-- layer-arrows -->', 1)[1].split('<!-- /layer-arrows -->', 1)[0]
    arrows = set()
    for line in block.splitlines():
        if '→' in line:
            importer, imported = line.split('→')
            arrows.update((importer.strip(), name.strip()) for name in imported.split(','))
    return arrows


def test_the_readme_draws_every_import_between_layers_and_no_other():
    """Each arrow of the README's layout is a real import, and each real one is drawn."""
    import grimp

    graph = grimp.build_graph(*PACKAGES)
    real = {(importer, imported) for importer in LAYERS for imported in LAYERS
            if importer != imported and graph.direct_import_exists(
                importer=importer, imported=imported, as_packages=True)}
    drawn = readme_arrows()
    assert drawn, 'no arrows found in the README'
    assert drawn - real == set(), 'drawn but not imported'
    assert real - drawn == set(), 'imported but not drawn'
