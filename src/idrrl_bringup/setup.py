from setuptools import find_packages, setup

package_name = 'idrrl_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', ['config/bringup.yaml', 'config/train-arm.yaml']),
        # For apt installs (ros2 launch); the wheels have no launch: idrrl-bringup is used there.
        ('share/' + package_name + '/launch', ['launch/bringup.launch.py']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Idrrlon maintainers',
    maintainer_email='maintainers@users.noreply.idrrlon.example',
    description='The graph level: the launcher (idrrl-bringup), training through the graph and '
                'the checks of graph runs.',
    license='Apache-2.0',
    extras_require={
        'test': [
            'pytest',
        ],
    },
    entry_points={
        'console_scripts': [
            'idrrl-bringup = idrrl_bringup.cli:main',
            'idrrl-graph-check = idrrl_bringup.graph_check:main',
            'idrrl-offline = idrrl_bringup.offline:main',
            'idrrl-train = idrrl_bringup.train:main',
        ],
    },
)
