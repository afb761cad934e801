from glob import glob

from setuptools import find_packages, setup

package_name = 'ludo_bridge'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='LUDO maintainers',
    maintainer_email='maintainers@ludo-robotics.org',
    description='Graph edge: MAVLink bridge node, SITL-style vehicle emulator, mission export, '
    'MCAP recorder node, Foxglove live view node, bag replay evaluation.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'mcap_recorder = ludo_bridge.recorder_node:main',
            'foxglove_view = ludo_bridge.live_view_node:main',
            'mavlink_bridge = ludo_bridge.bridge_node:main',
            'vehicle_emulator = ludo_bridge.emulator_cli:main',
        ],
        # `ludo <command>` subcommands this package adds (see ludo_bringup.cli).
        'ludo.commands': [
            'bag = ludo_bridge.bag:register',
            'mission = ludo_bridge.mission_cli:register',
            'vehicle = ludo_bridge.emulator_cli:register',
        ],
    },
)
