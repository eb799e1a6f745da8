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
        # the real-install paths: `ros2 launch avplug_nodes avplug.launch.py`; run_graph.sh --mode ros2's params file
        ('share/' + PACKAGE + '/launch', ['launch/avplug.launch.py']),
        ('share/' + PACKAGE + '/config', ['avplug_nodes/config/avplug.yaml']),
    ],
    install_requires=['setuptools', 'numpy'],
    zip_safe=True,
    maintainer='AVPLUG team',
    maintainer_email='avplug@example.com',
    description='AVPLUG node graph over ROS-free cores.',
    license='Apache-2.0',
    entry_points={'console_scripts': [
        # entry_points installs the SIGINT / SIGTERM handler before the node module's heavy imports
        'octree_mapper = avplug_nodes.entry_points:octree_mapper',
        'target_detector = avplug_nodes.entry_points:target_detector',
        'view_planner = avplug_nodes.entry_points:view_planner',
        'suction_grasp_planner = avplug_nodes.entry_points:suction_grasp_planner',
        'arm_executive = avplug_nodes.entry_points:arm_executive',
        'avplug_live = avplug_nodes.entry_points:avplug_live',  # the Foxglove live view
        'avplug-bag = avplug_nodes.entry_points:avplug_bag',
        'avplug-report = avplug_nodes.entry_points:avplug_report',
        # the DDS round-trip probes of the foundation tests: a 640x480 PointCloud2 between two processes
        'avplug-cloud-talker = avplug_nodes.entry_points:avplug_cloud_talker',
        'avplug-cloud-listener = avplug_nodes.entry_points:avplug_cloud_listener',
    ]},
)
