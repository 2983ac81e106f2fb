"""``colcon build`` puts every node under lib/ssl_omni_control and the configs under share."""

import os
import shutil
import subprocess
import sys

import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
EXECUTABLES = ('ssl_omni', 'omni_controller', 'omni_plant', 'omni_grsim_bridge')
SOURCE_ENTRIES = ('package.xml', 'setup.py', 'setup.cfg', 'resource', 'config',
                  'ssl_omni_control', 'ssl_omni_sim', 'msg_adapters')


@pytest.fixture(scope='module')
def install_space(tmp_path_factory):
    """Build a copy of the package with colcon; return its install folder."""
    colcon = os.path.join(os.path.dirname(sys.executable), 'colcon')
    if not os.path.exists(colcon):
        pytest.fail('colcon is not installed beside the interpreter (make test installs it)')
    work = tmp_path_factory.mktemp('colcon')
    source = work / 'src' / 'ssl_omni_control'
    for entry in SOURCE_ENTRIES:
        path = os.path.join(ROOT, entry)
        if os.path.isdir(path):
            shutil.copytree(path, source / entry,
                            ignore=shutil.ignore_patterns('__pycache__', '*.egg-info'))
        else:
            os.makedirs(source, exist_ok=True)
            shutil.copy(path, source / entry)
    result = subprocess.run(
        [colcon, 'build', '--base-paths', str(work / 'src'), '--build-base',
         str(work / 'build'), '--install-base', str(work / 'install'),
         '--event-handlers', 'console_direct-'],
        cwd=work, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return work / 'install' / 'ssl_omni_control'


@pytest.mark.parametrize('name', EXECUTABLES)
def test_executables_in_lib(install_space, name):
    """``ros2 run ssl_omni_control <name>`` finds the executable in lib/ssl_omni_control."""
    path = install_space / 'lib' / 'ssl_omni_control' / name
    assert path.is_file()
    assert os.access(path, os.X_OK)


def test_config_and_index_installed(install_space):
    """The configs, package.xml and the ament index marker are installed under share."""
    share = install_space / 'share'
    for config in sorted(os.listdir(os.path.join(ROOT, 'config'))):
        assert (share / 'ssl_omni_control' / 'config' / config).is_file(), config
    assert (share / 'ssl_omni_control' / 'package.xml').is_file()
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'ssl_omni_control').is_file()


def test_package_xml_declares_dependencies():
    """package.xml format 3, ament_python, with the exec and test dependencies."""
    text = open(os.path.join(ROOT, 'package.xml'), encoding='utf-8').read()
    assert '<package format="3">' in text
    assert '<build_type>ament_python</build_type>' in text
    for dependency in ('rclpy', 'geometry_msgs', 'nav_msgs', 'sensor_msgs', 'std_msgs',
                       'diagnostic_msgs', 'python3-numpy', 'python3-scipy', 'python3-numba',
                       'python3-yaml', 'python3-protobuf'):
        assert f'<exec_depend>{dependency}</exec_depend>' in text
    assert '<test_depend>python3-pytest</test_depend>' in text


def test_dds_profiles_installed_beside_the_nodes(install_space):
    """Both Fast DDS profiles the nodes choose from are installed with the package's code."""
    found = sorted(path.name for path in install_space.glob(
        'lib/python*/site-packages/ssl_omni_control/ros/fastdds_*.xml'))
    assert found == ['fastdds_loopback.xml', 'fastdds_profile.xml'], found
