"""ament_python package emv_bringup."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'emv_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EMV testbench developers',
    maintainer_email='dev@emv-bench.local',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={'console_scripts': [
        'analyze = emv_bringup.bag_report:main',
        'compare = emv_bringup.compare:main',
        'composed = emv_bringup.composed:main',
        'fault_drill = emv_bringup.fault_drill:main',
        'live_view = emv_bringup.live_node:main',
        'bag_recover = emv_bringup.recover:main',
        'recorder_node = emv_bringup.recorder_node:main',
        'replay = emv_bringup.replay:main',
        'scorecard = emv_bringup.scorecard:main',
        'study = emv_bringup.study:main',
    ]},
)
