from setuptools import find_packages, setup

PACKAGE = 'avplug_msgs_py'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={'avplug_msgs_py': ['config/*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        # FASTRTPS_DEFAULT_PROFILES_FILE on a real install (run_graph.sh --mode ros2, avplug.launch.py)
        ('share/' + PACKAGE + '/config', ['avplug_msgs_py/config/fastdds_large_data.xml']),
    ],
    install_requires=['setuptools', 'numpy'],
    zip_safe=True,
    maintainer='AVPLUG team',
    maintainer_email='avplug@example.com',
    description='AVPLUG contract package: names, QoS and numpy codecs for standard ROS 2 messages.',
    license='Apache-2.0',
)
