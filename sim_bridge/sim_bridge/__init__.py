"""sim_bridge: a pybullet stand-in for a Fetch with a wrist RGB-D camera and a suction cup.

ROS-free core modules (scenes, camera, arm, grasp execution) plus the ``sim_bridge`` node and ``avplug-bench``. This
package may import ``avplug_nodes`` and ``avplug_msgs_py``; they never import it.
"""
