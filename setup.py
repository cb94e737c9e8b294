"""ament_python build of adl_slew (colcon on a ROS install, or plain pip)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'adl_slew'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools', 'numpy>=1.26', 'scipy>=1.11', 'pyyaml', 'matplotlib'],
    extras_require={
        # dask.distributed: the sweep's cluster backend and its LocalCluster test.
        'test': ['pytest', 'flake8', 'dask[distributed]'],
        # ROS 2 Jazzy from PyPI, for machines without a ROS install (a ROS install provides
        # rclpy and the messages through apt/rosdep instead).
        'ros': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces', 'mcap',
                'mcap-ros2-support', 'rosbags'],
    },
    zip_safe=True,
    maintainer='adl_slew developers',
    maintainer_email='adl-slew@example.org',
    description='Slewing flexible-structure testbed with adaptive deflection-limiting shaping',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'adl-slew = adl_slew.tools.cli:main',
            # The testbed's nodes (executable name = node name, for `ros2 run adl_slew ...`).
            'plant_sim = adl_slew.nodes.plant_sim:main',
            'sensor_publisher = adl_slew.nodes.sensor_publisher:main',
            'etfe_estimator = adl_slew.nodes.etfe_estimator:main',
            'adl_controller = adl_slew.nodes.adl_controller:main',
            'recorder = adl_slew.nodes.recorder:main',
        ],
    },
)
