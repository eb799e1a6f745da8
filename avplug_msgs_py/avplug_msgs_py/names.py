"""Every topic, service and frame name of the AVPLUG graph.

Nodes use these constants, never string literals, so a remapping or a rename happens here only. Each module that
defines how a payload travels in standard types (``voxel_grid``, ``grasp_msgs``, ``plan_msgs``, ``sim_msgs``,
``status``) documents its convention next to its codec.
"""

# --- frames ---------------------------------------------------------------------------------------------------
WORLD_FRAME = 'world'  # origin at the worksurface centre, z up against gravity, worksurface at z = 0
CAMERA_OPTICAL_FRAME = 'wrist_camera_optical_frame'  # +z optical axis (= suction approach), +x right, +y down
BASE_FRAME = 'base_link'
# the worksurface: by the contract's definition coincident with WORLD_FRAME (a fixed frame for /tf_static and the
# live view, so a TF tree has a named static child to draw)
WORKSURFACE_FRAME = 'worksurface'

# --- time and transforms (no tf2 wheels: /tf is written into bags by the recorder and served by the live view,
# both built from CAMERA_POSE_TOPIC; /clock comes from sim_bridge or `avplug-bag play` when use_sim_time is set)
CLOCK_TOPIC = '/clock'  # rosgraph_msgs/Clock
TF_TOPIC = '/tf'  # tf2_msgs/msg/TFMessage, world -> wrist_camera_optical_frame per camera pose
TF_STATIC_TOPIC = '/tf_static'  # tf2_msgs/msg/TFMessage, the fixed frames, latched

# --- camera topics (CONTRACT.md; published by sim_bridge or a real driver remapped onto them) ------------------
COLOR_IMAGE_TOPIC = '/wrist_camera/color/image_raw'  # sensor_msgs/Image rgb8
DEPTH_IMAGE_TOPIC = '/wrist_camera/depth/image_raw'  # sensor_msgs/Image 32FC1, metres, NaN = no return
DEPTH_CAMERA_INFO_TOPIC = '/wrist_camera/depth/camera_info'  # sensor_msgs/CameraInfo
POINTS_TOPIC = '/wrist_camera/points'  # sensor_msgs/PointCloud2 float32 x,y,z in CAMERA_OPTICAL_FRAME
CAMERA_POSE_TOPIC = '/wrist_camera/pose'  # geometry_msgs/PoseStamped in WORLD_FRAME, same stamp as the images
JOINT_STATES_TOPIC = '/joint_states'  # sensor_msgs/JointState

# --- octree_mapper ----------------------------------------------------------------------------------------------
SUPPORT_PLANE_TOPIC = '/avplug/map/support_plane'  # nav_msgs/OccupancyGrid, the voxel layer at z = 0
OCCUPIED_VOXELS_TOPIC = '/avplug/map/occupied_voxels'  # sensor_msgs/PointCloud2 (x,y,z), for RViz / Foxglove
VOXEL_MAP_TOPIC = '/avplug/map/voxels'  # the full 3-state map, see avplug_msgs_py.voxel_grid
MAP_RESET_SERVICE = '/avplug/map/reset'  # std_srvs/Trigger
GET_SUPPORT_PLANE_SERVICE = '/avplug/map/get_support_plane'  # nav_msgs/GetMap

# --- target_detector --------------------------------------------------------------------------------------------
TARGET_MASK_TOPIC = '/avplug/target/mask'  # sensor_msgs/Image mono8 (255 = target), header of the colour image
TARGET_POINTS_TOPIC = '/avplug/target/points'  # sensor_msgs/PointCloud2 x,y,z in WORLD_FRAME (may be empty)

# --- suction_grasp_planner --------------------------------------------------------------------------------------
PLAN_GRASP_SERVICE = '/avplug/grasp/plan'  # see avplug_msgs_py.grasp_msgs
GRASP_POSE_TOPIC = '/avplug/grasp/pose'  # geometry_msgs/PoseStamped, the chosen grasp
GRASP_CANDIDATES_TOPIC = '/avplug/grasp/candidates'  # visualization_msgs/MarkerArray

# --- view_planner -----------------------------------------------------------------------------------------------
PLAN_VIEW_SERVICE = '/avplug/planner/plan'  # see avplug_msgs_py.plan_msgs
CHOSEN_VIEW_TOPIC = '/avplug/planner/chosen_view'  # geometry_msgs/PoseStamped (camera optical frame pose)
CANDIDATE_VIEWS_TOPIC = '/avplug/planner/candidates'  # geometry_msgs/PoseArray
CANDIDATE_GAINS_TOPIC = '/avplug/planner/gains'  # visualization_msgs/MarkerArray coloured by gain
PLAN_TIME_TOPIC = '/avplug/planner/plan_time_ms'  # std_msgs/Float64
PLANNER_RESET_SERVICE = '/avplug/planner/reset'  # std_srvs/Trigger: new episode (GridSearch forgets its visits)
# nav_msgs/GetPlan, see avplug_msgs_py.plan_msgs.make_refused_view_request: the arm refused a move to the view
# (goal = its camera pose), so the planner proposes something else next (EpisodeIO.note_refused over ROS)
PLANNER_NOTE_REFUSED_SERVICE = '/avplug/planner/note_refused'
PLANNER_STATUS_TOPIC = '/avplug/planner/status'  # std_msgs/String, one JSON object per plan (latched), see plan_msgs

# --- arm_executive ----------------------------------------------------------------------------------------------
EXECUTIVE_STATUS_TOPIC = '/avplug/executive/status'  # std_msgs/String, one JSON object (avplug_msgs_py.status)

# --- sim_bridge (sim-only namespace and commands) ---------------------------------------------------------------
SIM_TARGET_MASK_TOPIC = '/sim/target_mask'  # sensor_msgs/Image mono8 ground-truth mask, same stamp as the images
SIM_SCENE_MARKERS_TOPIC = '/sim/scene_markers'  # visualization_msgs/MarkerArray of the scene's meshes
# motion / grasp / reset commands: see avplug_msgs_py.sim_msgs

# --- avplug-cloud-talker / avplug-cloud-listener (DDS round-trip probe, avplug_nodes.tools.cloud_probe) ---------
PROBE_CLOUD_TOPIC = '/avplug/probe/cloud'  # sensor_msgs/PointCloud2, the talker's deterministic 640x480 cloud
PROBE_ACK_TOPIC = '/avplug/probe/cloud_ack'  # std_msgs/String, one JSON object: the listener's digest of the cloud
SIM_MOVE_CAMERA_SERVICE = '/sim/move_camera'  # nav_msgs/srv/GetPlan, see avplug_msgs_py.sim_msgs
SIM_EXECUTE_GRASP_SERVICE = '/sim/execute_grasp'  # nav_msgs/srv/GetPlan, see avplug_msgs_py.sim_msgs
SIM_GRASP_RESULT_TOPIC = '/sim/grasp_result'  # std_msgs/String (latched) JSON outcome of the last grasp execution
SIM_RESET_SCENE_SERVICE = '/sim/reset_scene'  # std_srvs/srv/Trigger: rebuild with the node's scene/tier/seed
SIM_STATUS_TOPIC = '/sim/status'  # std_msgs/String (latched) JSON: the sim_bridge's last event (move refusals...)

# --- who provides what (node names, for messages that say which node is missing) ---------------------------------
PROVIDERS = {
    CAMERA_POSE_TOPIC: 'sim_bridge (or the robot camera driver)',
    SIM_MOVE_CAMERA_SERVICE: 'sim_bridge (or the arm driver)',
    SIM_EXECUTE_GRASP_SERVICE: 'sim_bridge (or the arm driver)',
    SIM_RESET_SCENE_SERVICE: 'sim_bridge',
    SIM_GRASP_RESULT_TOPIC: 'sim_bridge (or the arm driver)',
    SUPPORT_PLANE_TOPIC: 'octree_mapper',
    VOXEL_MAP_TOPIC: 'octree_mapper',
    MAP_RESET_SERVICE: 'octree_mapper',
    TARGET_POINTS_TOPIC: 'target_detector',
    TARGET_MASK_TOPIC: 'target_detector',
    PLAN_GRASP_SERVICE: 'suction_grasp_planner',
    PLAN_VIEW_SERVICE: 'view_planner',
    PLANNER_RESET_SERVICE: 'view_planner',
    PLANNER_NOTE_REFUSED_SERVICE: 'view_planner',
    PLANNER_STATUS_TOPIC: 'view_planner',
}


def provider_of(name: str) -> str:
    """The node that provides a topic or service of the graph (for error messages), or '?'."""
    return PROVIDERS.get(name, '?')

# a topic each service's node publishes, its publisher created right after the node's services: a new publisher on it
# (a new endpoint id) while a call is in flight means the node was restarted, serves again, and will never answer the
# old request (the executive sends it again)
SERVICE_NODE_TOPICS = {
    PLAN_GRASP_SERVICE: GRASP_CANDIDATES_TOPIC,
    PLAN_VIEW_SERVICE: PLANNER_STATUS_TOPIC,
    PLANNER_RESET_SERVICE: PLANNER_STATUS_TOPIC,
    PLANNER_NOTE_REFUSED_SERVICE: PLANNER_STATUS_TOPIC,
    MAP_RESET_SERVICE: SUPPORT_PLANE_TOPIC,
    SIM_MOVE_CAMERA_SERVICE: SIM_STATUS_TOPIC,
    SIM_EXECUTE_GRASP_SERVICE: SIM_STATUS_TOPIC,
    SIM_RESET_SCENE_SERVICE: SIM_STATUS_TOPIC,
}
