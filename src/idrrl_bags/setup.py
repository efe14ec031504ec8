from setuptools import find_packages, setup

package_name = 'idrrl_bags'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Idrrlon maintainers',
    maintainer_email='maintainers@users.noreply.idrrlon.example',
    description=('Episode bags: writer, reader, salvage, run index, splitter, replay; '
                 'the recorder and replay nodes.'),
    license='Apache-2.0',
    extras_require={
        'test': [
            'pytest',
        ],
    },
    entry_points={
        'console_scripts': [
            'recorder = idrrl_bags.recorder_node:main',
            'idrrl-replay = idrrl_bags.replay_node:main',
            'idrrl-bag = idrrl_bags.bag_tool:main',
        ],
    },
)
