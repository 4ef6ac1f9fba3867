"""Build script of the dc_plant ament_python package."""

from setuptools import find_packages, setup

package_name = 'dc_plant'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    # The built-in MuJoCo models' MJCF files, found next to dc_plant/model/mujoco_plant.py.
    package_data={'dc_plant.model': ['mjcf/*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dc-control developers',
    maintainer_email='dev@dc-control.invalid',
    description=(
        'Simulated plants (the paper example, linear and MuJoCo models) for the dc-control '
        'stack, and the plant node.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'plant = dc_plant.plant_node:main',
        ],
    },
)
