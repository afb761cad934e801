from glob import glob

from setuptools import find_packages, setup

package_name = 'ludo_bringup'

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
    description='How the LUDO stack is started: the ludo CLI, node orchestrator, default '
    'parameter YAMLs, end-to-end demo, ludo doctor.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ludo = ludo_bringup.cli:console_main',
        ],
        # `ludo <command>` subcommands this package adds (see ludo_bringup.cli).
        'ludo.commands': [
            'run = ludo_bringup.run:register',
        ],
    },
)
