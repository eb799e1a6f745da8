# AVPLUG: the one parameters file of the node graph (ros2 params-file format).
# ros_ws/run_graph.sh passes it to every node with `--ros-args --params-file` and overrides scene / tier / seed /
# policy (and the executive's result_path) with `-p` from its command line. A node ignores parameters it does not
# declare, so the shared `/**` section reaches every node that wants it.
/**:
  ros__parameters:
    scene: tabletop        # tabletop | counter
    tier: 1                # 1 | 2 | 3 (clutter level, seed §4)
    seed: 0                # scene seed: scene, initial view and planner randomness derive from it
    policy: avplug         # avplug | gridsearch (the view_planner's policy; the executive records it)
    target: a19_bulb       # a19_bulb | mug | cracker_box | mustard_bottle: the known target the sim_bridge places
                           # and whose packaged model (avplug_nodes/models/<target>.stl) the view_planner plans with

sim_bridge:
  ros__parameters:
    idle_rate_hz: 1.0      # idle-rate republication of the current frame (same stamp)

octree_mapper:
  ros__parameters:
    resolution_m: 0.01     # start-up (and resolution_rule: fixed) resolution; the seed rule changes it per episode

view_planner:
  ros__parameters:
    # AVPLUG step 8 (core/view_planner.py, core/graspability.py): once target points are seen, also score each
    # view by G, the expected graspable target area from it (normals within the grasp planner's psi of the optical
    # axis, a sealing 15 mm ring, a free line of sight; plus the registered model's unseen surface):
    # score = alpha * (Delta I + graspability_weight * G) - (1 - alpha) * L / (pi r). Off: steps 1-7 exactly (the
    # seed's AVPLUG). On by default: fewer steps on the mug, box and bottle (README and docs/MEASUREMENTS.md, issue 14).
    graspability_gain: true
    graspability_weight: 2.0          # lambda: a view with G = 1 is worth two whole unknown fractions
    graspability_unknown_prior: 0.5   # P(free) of unknown voxels within the gripper length of a contact
    graspability_model_weight: 1.0    # confidence of the registered model's unseen surface (x inlier fraction;
                                      # halved when surface-ambiguous); 0: observed surface only, no registration
    graspability_reference_cups: 3.0  # A_ref = 3 cup areas (capped at the model's best single-view area): G
                                      # saturates there, then travel decides between views
    graspability_elements: 600        # surface elements over the whole model (sets their spacing)
    num_grasp_views: 24               # elements the grasp views are aimed at along their normals, 7 directions each
    grasp_view_tilt_deg: 10.0         # tilt of 6 of those directions from the normal (below psi = 15 deg)
    grasp_view_off_axis_deg: 0.0      # cameras this far around each grasp view's axis line, looking parallel (0: none)
    max_graspability_rays: 20000      # (view, element) pairs cast for G per plan
    graspability_noise_model: true    # with the grasp planner's sensor noise (depth_noise_*), seen rings discount it
    graspability_tool_check: false    # test the gripper's approach sweep of the best views against occupied voxels
    tool_check_max_views: 24          # views tool-tested per plan, best first, at most
    tool_check_max_pairs: 64          # (view, element) pairs tool-tested per view, at most
    # G judges the seen surface by the grasp planner's tests: this node also declares the suction_grasp_planner's
    # cup, psi, planarity and sensor-noise parameters under their names (core/graspability.py GAIN_GRASP_FIELDS);
    # set them for both nodes alike (run_graph.sh and the launch file pass --sensing realistic's to both)

arm_executive:
  ros__parameters:
    max_steps: 212              # H (seed §4)
    resolution_rule: seed       # seed: 1 cm when the target starts fully occluded, else 3 cm (seed §4) | fixed: the
                                # mapper's resolution_m
    execute_grasp: true         # approach, suction, extraction through the sim after a grasp is found
    reset_scene: false          # call the sim's reset service first (else start from the current view)
    # result_path: set by the launcher with -p (<out>/result.json); a node-specific entry here would win over -p
    episode_time_limit_s: 0.0   # 0 = no whole-episode limit (every single wait is bounded anyway)
    startup_timeout_s: 60.0     # first camera pose (graph start-up, numba compiles)
    service_wait_s: 30.0        # how long a (vanished) service is waited for before a call fails
    service_retries: 2          # re-sends after a call got no answer in time
    observe_timeout_s: 30.0     # mapper's support plane with the frame's stamp
    target_points_timeout_s: 15.0
    plan_grasp_timeout_s: 30.0
    plan_view_timeout_s: 30.0
    move_timeout_s: 30.0
    grasp_exec_timeout_s: 60.0
    reset_timeout_s: 60.0
    planner_status_timeout_s: 2.0  # the planner status JSON that comes with each plan
    stale_timeout_s: 30.0       # grasp answers for an older frame are asked again for this long
    stale_retry_delay_s: 0.2
    fresh_start: true            # reset the map and take a fresh frame once the whole graph is up
    plan_view_recaptures: 2     # planner inputs missing (e.g. it restarted): fresh frame, ask again
    max_move_attempts: 8        # a refused move tries the next-ranked view of the same plan
    refusal_replans: 100        # every tried view refused: plan again (not a step), this many times
    linger_s: 0.5
