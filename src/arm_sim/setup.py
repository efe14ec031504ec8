from glob import glob

from setuptools import find_packages, setup

package_name = 'arm_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Idrrlon maintainers',
    maintainer_email='maintainers@users.noreply.idrrlon.example',
    description='Ball-balancing arm simulator: pure physics and a thin rclpy node.',
    license='Apache-2.0',
    extras_require={
        'test': [
            'pytest',
        ],
    },
    entry_points={
        'console_scripts': [
            'arm_sim = arm_sim.node:main',
        ],
    },
)
