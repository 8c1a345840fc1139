"""ament_python package emv_plant."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'emv_plant'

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
    zip_safe=True,
    maintainer='EMV testbench developers',
    maintainer_email='dev@emv-bench.local',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={'console_scripts': ['plant_node = emv_plant.plant_node:main',
                                      'driver_node = emv_plant.driver_node:main',
                                      'fake_device = emv_plant.fake_device:main',
                                      'guard = emv_plant.guard:main']},
)
