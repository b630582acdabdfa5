import glob

from setuptools import find_packages, setup

package_name = 'fastmap_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={'fastmap_ros': ['model/weights/*.safetensors']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/params', glob.glob('params/*.yaml')),
        # ament layout for `ros2 run` after a plain `pip install .` (wheels skip install_scripts)
        ('lib/' + package_name, ['scripts/completer', 'scripts/bag_complete']),
        ('share/' + package_name + '/bags', glob.glob('bags/*.mcap') + glob.glob('bags/*.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='fastmap_ros maintainers',
    maintainer_email='maintainers@fastmap-ros.org',
    description='Real-time semantic map completion (FastMap) for object-goal navigation.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'completer = fastmap_ros.ros.completer_node:script_main',
            'bag_complete = fastmap_ros.offline.bag_complete:script_main',
        ],
    },
)
