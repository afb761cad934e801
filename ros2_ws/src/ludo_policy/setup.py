from glob import glob

from setuptools import find_packages, setup

package_name = 'ludo_policy'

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
    # `ludo benchmark --ray`: pip install .[ray] (or -r
    # requirements-ray.txt at the repository root)
    extras_require={'ray': ['ray==2.60.0']},
    zip_safe=True,
    maintainer='LUDO maintainers',
    maintainer_email='maintainers@ludo-robotics.org',
    description='Active observation policies: memory encoder, dual-branch dueling DQN, '
    'WMPL/AOD-JEPA and baselines, trainer, benchmark, policy node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'policy = ludo_policy.policy_node:main',
        ],
        # `ludo <command>` subcommands this package adds (see ludo_bringup.cli).
        'ludo.commands': [
            'policy = ludo_policy.cli:register',
            'benchmark = ludo_policy.benchmark.cli:register',
        ],
    },
)
