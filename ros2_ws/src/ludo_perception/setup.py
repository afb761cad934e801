from glob import glob

from setuptools import find_packages, setup

package_name = 'ludo_perception'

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
    description='ResNet18 target classifier (train/eval/infer), scene purification, per-view '
    'caches, passive recognition benchmark, perception node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'perception = ludo_perception.perception_node:main',
            'detection = ludo_perception.detection_node:main',
        ],
        # `ludo <command>` subcommands this package adds (see ludo_bringup.cli).
        'ludo.commands': [
            'perception = ludo_perception.cli:register_perception',
            'cache = ludo_perception.cli:register_cache',
            'detector = ludo_perception.detector_cli:register_detector',
        ],
    },
)
