"""Packaging of ssl_omni_control: one ROS 2 package holding three Python packages."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = 'ssl_omni_control'

setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    packages=find_packages(include=['ssl_omni_control*', 'ssl_omni_sim*', 'msg_adapters*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml']),
        ('share/' + PACKAGE_NAME + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'numba', 'PyYAML', 'matplotlib', 'tqdm',
                      'mcap-ros2-support', 'protobuf'],
    package_data={'ssl_omni_control.ros': ['fastdds_profile.xml', 'fastdds_loopback.xml'],
                  'ssl_omni_sim.grsim.proto': ['*.proto']},
    zip_safe=False,
    maintainer='ssl_omni_control developers',
    maintainer_email='ssl-omni-control@example.org',
    description='Model, simulated plant and controllers of an omnidirectional SSL robot.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ssl_omni = ssl_omni_sim.cli.main:main',
            'omni_controller = ssl_omni_control.ros.controller_node:main',
            'omni_plant = ssl_omni_sim.ros.plant_node:main',
            'omni_grsim_bridge = ssl_omni_sim.ros.grsim_bridge:main',
        ],
    },
)
