from setuptools import find_packages, setup

PACKAGE = 'avplug_nodes'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={'avplug_nodes': ['models/*.stl', 'config/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=['setuptools', 'numpy'],
    zip_safe=True,
    maintainer='AVPLUG team',
    maintainer_email='avplug@example.com',
    description='AVPLUG node graph over ROS-free cores.',
    license='Apache-2.0',
    entry_points={'console_scripts': [
        'octree_mapper = avplug_nodes.octree_mapper_node:main',
        'target_detector = avplug_nodes.target_detector_node:main',
        'view_planner = avplug_nodes.view_planner_node:main',
        'suction_grasp_planner = avplug_nodes.suction_grasp_planner_node:main',
        'arm_executive = avplug_nodes.arm_executive_node:main',
        'avplug-bag = avplug_nodes.tools.bag:main',
        'avplug-report = avplug_nodes.tools.report:main',
        # the DDS round-trip probes of the foundation tests: a 640x480 PointCloud2 between two processes
        'avplug-cloud-talker = avplug_nodes.tools.cloud_probe:talker_main',
        'avplug-cloud-listener = avplug_nodes.tools.cloud_probe:listener_main',
    ]},
)
