"""Build script for the aeroelastic_twin ament_python package.

Runtime dependencies are declared in package.xml (for rosdep/colcon users) and
pinned in requirements.txt (for the pip/venv route); install_requires stays
minimal as in other ament_python packages.
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = 'aeroelastic_twin'

# ROS 2 node executables, installed to lib/aeroelastic_twin/ (see setup.cfg)
# so that `ros2 run aeroelastic_twin <name>` finds them.
NODE_EXECUTABLES = (
    'simulator',
    'estimator',
    'rerun_logger',
    'recorder',
    'player',
    'session',
)

setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml']),
        ('share/' + PACKAGE_NAME + '/config', sorted(glob('config/*.yaml')) + ['config/fastdds.xml']),
        ('share/' + PACKAGE_NAME + '/config/mappings', sorted(glob('config/mappings/*.yaml'))),
        ('share/' + PACKAGE_NAME + '/launch', sorted(glob('launch/*.launch.py'))),
        ('share/' + PACKAGE_NAME + '/data/bristol-flutter-rig', sorted(glob('data/bristol-flutter-rig/*.md'))
         + ['data/bristol-flutter-rig/LICENSE']),
        ('share/' + PACKAGE_NAME + '/data/bristol-flutter-rig/model1',
         sorted(glob('data/bristol-flutter-rig/model1/*.mat'))),
    ],
    install_requires=['setuptools'],
    python_requires='>=3.11',
    zip_safe=True,
    maintainer='aeroelastic_twin maintainers',
    maintainer_email='aeroelastic-twin@example.com',
    description='Digital twin of a pitch-plunge aeroelastic wind-tunnel rig.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'aeroelastic-twin = aeroelastic_twin.cli:main',
        ]
        + [f'{name} = aeroelastic_twin.nodes.{name}:main' for name in NODE_EXECUTABLES],
    },
)
