from setuptools import find_packages, setup

package_name = 'idrrl_learner'

setup(
    name=package_name,
    version='0.1.0',
    # Subpackages (idrrl_learner.domains, idrrl_learner.experiments, ...) are found, not listed.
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
    description='IDRRL core library, experiments and the rclpy learner node.',
    license='Apache-2.0',
    extras_require={
        'test': [
            'pytest',
        ],
    },
    entry_points={
        'console_scripts': [
            'idrrl-experiment = idrrl_learner.experiments.cli:main',
            'idrrl-evaluate = idrrl_learner.evaluate:main',
            'learner = idrrl_learner.node:main',
        ],
    },
)
