"""Build script of the dc_designer ament_python package."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'dc_designer'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dc-control developers',
    maintainer_email='dev@dc-control.invalid',
    description=(
        'Data-conforming robust LQR design core (statistics, vertices, hull, SDPs, '
        'certificate), the designer node and offline tools.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'designer = dc_designer.node.designer_node:main',
            'designer_lifecycle = dc_designer.node.designer_lifecycle_node:main',
            'design = dc_designer.experiments.design_cli:main',
            'reproduce = dc_designer.experiments.reproduce:main',
            'iterate = dc_designer.experiments.iterate:main',
            'live_demo = dc_designer.harness.live_demo:main',
            'bench = dc_designer.harness.bench:main',
            'soak = dc_designer.harness.soak:main',
            'supervisor_trace = dc_designer.harness.supervisor_trace:main',
            'affine = dc_designer.experiments.affine:main',
            'sweep = dc_designer.experiments.sweep:main',
        ],
    },
)
