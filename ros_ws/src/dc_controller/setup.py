"""Build script of the dc_controller ament_python package."""

from setuptools import find_packages, setup

package_name = 'dc_controller'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dc-control developers',
    maintainer_email='dev@dc-control.invalid',
    description=(
        'State-feedback controller node applying u = K x + v with validated, atomically '
        'swapped gains.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'controller = dc_controller.controller_node:main',
            'controller_lifecycle = dc_controller.controller_lifecycle_node:main',
            'bridge = dc_controller.bridge_node:main',
        ],
    },
)
