"""Build script of the dc_common ament_python package."""

from setuptools import find_packages, setup

package_name = 'dc_common'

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
        'What every dc-control node shares: the interface contract (names, QoS, diagnostics '
        'keys), the gain wire format, validation, the parameter schema and the node runtime.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
)
