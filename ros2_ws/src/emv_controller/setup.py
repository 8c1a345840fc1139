"""ament_python package emv_controller."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'emv_controller'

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
    entry_points={'emv_controller.cores': [   # emv_controller.interface.GROUP
        'clf = emv_controller.clf:SontagController',
        'flatness = emv_controller.flatness:FlatnessController',
        'lqr = emv_controller.lqr_observer:LQRObserverController',
        'pi = emv_controller.pi_current:PICurrentController',
        'posflux = emv_controller.posflux:PositionFluxController',
    ], 'console_scripts': [
        'controller_node = emv_controller.controller_node:main',
        'open_loop_node = emv_controller.open_loop_node:main',
        'realtime_loop = emv_controller.realtime_node:main',
    ]},
)
