"""ament_python package edgefbg_ros; also installs with pip into a plain venv.

colcon: `colcon build --packages-select edgefbg_ros` puts the executables under
`install/edgefbg_ros/lib/edgefbg_ros` (setup.cfg), where `ros2 run` looks for them.
pip:    `pip install -c constraints.txt -e '.[ros,train,dev]'` (see README.md).

`install_requires` is what the nodes need (`driver`, `infer`, `recorder`, `player`, `viewer`;
test/package/test_runtime_dependencies.py); the offline pipeline (`edgefbg train`, `tune`,
`evaluate`, ...) adds the `offline` extra, training also torch (`train` = `offline` + torch).
Beside a system ROS: `pip install --no-deps -e .` and the runtime packages apt lacks
(docs/usage.md, Installing).
"""
from glob import glob

from setuptools import find_packages, setup

package_name = 'edgefbg_ros'

RUNTIME = [
    'setuptools',
    'numpy>=1.26',
    'scipy>=1.11',          # the driver's default backend `sim` (the digital twin)
    'pyyaml>=6',            # bag metadata and QoS profiles
    'onnxruntime>=1.18',    # infer
    'rosbags>=0.10.9',      # CDR (de)serialisation: recorder, player, viewer, the replay backend
    'mcap>=1.2',            # bags: recorder, player, the replay backend
    'aiohttp>=3.9',         # viewer
]
OFFLINE = [
    'matplotlib>=3.8',
    'scikit-learn>=1.4',
    'tqdm>=4.66',
    'onnx>=1.16',
    'optuna>=4.0',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks']),
    package_data={'edgefbg_ros.sim.real_shapes': ['*/label.txt.gz', 'LICENSE', 'README.md'],
                  'edgefbg_ros.viewer': ['static/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config',
         glob('config/*.yaml') + glob('config/*.rviz') + glob('config/*.json')),
        ('share/' + package_name + '/models', glob('models/*.onnx') + glob('models/*.md')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.xml')),
    ],
    python_requires='>=3.10',
    install_requires=RUNTIME,
    extras_require={
        'ros': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces'],
        'offline': OFFLINE,
        'train': [*OFFLINE, 'torch==2.13.0', 'psycopg2-binary>=2.9'],
        'seabreeze': ['seabreeze>=2.9'],
        'foxglove': ['foxglove-sdk>=0.30'],
        'dev': ['pytest>=8', 'pytest-timeout>=2.3', 'hypothesis>=6.100', 'ruff>=0.6',
                'mcap-ros2-support>=0.5', 'seabreeze>=2.9', 'foxglove-sdk>=0.30'],
    },
    zip_safe=True,
    maintainer='edgefbg_ros developers',
    maintainer_email='edgefbg@example.org',
    description='Edge-FBG fiber shape sensing for ROS 2 Jazzy',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'driver = edgefbg_ros.nodes.driver:main',
            'infer = edgefbg_ros.nodes.infer:main',
            'recorder = edgefbg_ros.nodes.recorder:main',
            'player = edgefbg_ros.nodes.player:main',
            'viewer = edgefbg_ros.nodes.viewer:main',
            'markers = edgefbg_ros.nodes.markers:main',
            'edgefbg = edgefbg_ros.cli:main',
        ],
    },
)
