from glob import glob

from setuptools import find_packages, setup

package_name = 'ludo_msgs_py'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['fastdds_profile.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools', 'numpy'],
    zip_safe=True,
    maintainer='LUDO maintainers',
    maintainer_email='maintainers@ludo-robotics.org',
    description=(
        'LUDO interface contract: topic table, QoS, frames, versioned JSON records and codecs '
        'between domain data and common_interfaces messages.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ludo_echo = ludo_msgs_py.echo_node:main',
        ],
    },
)
