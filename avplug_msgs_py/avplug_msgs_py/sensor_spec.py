"""Published numbers of the wrist camera's depth sensor, and the grasp planner's settings for it (imports nothing).

FACTS.md: Fetch's head camera is a Primesense Carmine 1.09, "best calibrated 0.35-1.4 m" (the short-range Carmine's
specified operating range). The simulator's sensor model (``sim_bridge.sensing.SensingParams``) takes its depth range
from here. ``NOISY_SENSOR_GRASP_PARAMS`` are the robot-side grasp planner's settings for such a sensor
(``SuctionGraspParams`` fields), as one configures them for a real camera; the launchers (``ros_ws/run_graph.sh
--sensing realistic``, ``avplug.launch.py sensing:=realistic``) and the benchmark (``--sensing realistic``,
``sim_bridge.robot_side.robot_grasp_params``) give them to the planner with the realistic sensor model:

* ``sensor_near_m``: the near limit; a surface nearer returns nothing, so large holes may hide an obstacle.
* ``depth_noise_base_m``, ``depth_noise_quad_m_per_m2``: the axial noise sigma_z(z) (``axial_noise_sigma_m``), which
  the planner discounts from the cup ring's plane-fit residual (the noise alone is ~1.1 mm there, more than the
  1 mm of q = 0.75) and by whose share in the pixel normals it widens their psi prefilter
  (``normal_noise_allowance_sigmas``: ~13 deg of tilt per image axis at 1.3 mm, as much as psi).

The structured-light geometry (``sim_bridge.sensing.SensingParams`` cites the sources): the projector sits
``PRIMESENSE_BASELINE_M`` from the depth camera along its +x axis (``PRIMESENSE_PROJECTOR_SIDE``), so a projector
shadow is a band left of every foreground edge; surfaces seen at more than ``GRAZING_DROPOUT_DEG`` from their normal
return nothing.
"""
CARMINE_NEAR_M = 0.35  # m: nearer surfaces return nothing
CARMINE_FAR_M = 1.4  # m: the far end of the calibrated range
PRIMESENSE_BASELINE_M = 0.075  # m: projector - IR camera base length
PRIMESENSE_PROJECTOR_SIDE = 1  # +1: the projector at the depth camera's +x (image right)
GRAZING_DROPOUT_DEG = 75.0  # deg: incidence beyond which a structured-light return is lost

# axial depth noise of a Kinect-class structured-light sensor, sigma_z(z) = base + quad * (z - z0)^2 (Nguyen, Izadi,
# Lovell 2012, 3DIMPVT, eq. 2, for surfaces facing the camera): the simulator's model and the planner's discount
NGUYEN_AXIAL_BASE_M = 0.0012  # m
NGUYEN_AXIAL_QUAD_M_PER_M2 = 0.0019  # m / m^2
NGUYEN_AXIAL_Z0_M = 0.4  # m


def axial_noise_sigma_m(z_m, base_m: float = NGUYEN_AXIAL_BASE_M, quad_m_per_m2: float = NGUYEN_AXIAL_QUAD_M_PER_M2,
                        z0_m: float = NGUYEN_AXIAL_Z0_M):
    """sigma_z (metres) of the axial depth noise at depth ``z_m`` (metres; a float or a numpy array)."""
    return base_m + quad_m_per_m2 * (z_m - z0_m) ** 2


NOISY_SENSOR_GRASP_PARAMS = {'sensor_near_m': CARMINE_NEAR_M, 'depth_noise_base_m': NGUYEN_AXIAL_BASE_M,
                             'depth_noise_quad_m_per_m2': NGUYEN_AXIAL_QUAD_M_PER_M2}
