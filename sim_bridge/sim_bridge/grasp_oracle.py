"""Is the target graspable from this view? The simulator's answer, for the benchmark and the start-view sampler.

Two oracles (``ORACLES``), both returning the robot-side planner's result type (``GraspPlanResult``, the best grasp
first), so the episode loop treats them alike:

* ``'dexnet3'`` — the seed's simulation protocol (§4: "we use a grasp planner based on Dex-Net 3.0 as an oracle";
  ``sim_bridge.dexnet_oracle``): the suction grasps precomputed on the known target mesh (seal and robust wrench
  resistance, cached per mesh), posed with the target's **true** pose, are matched to the rendered view — contact
  visible (not occluded), approach within psi = 15 deg of the optical axis, q >= 0.75 for the current gravity — and,
  best first, the tool's straight path from the camera to the contact and the 0.3 m lift are checked against the
  true scene (``grasp_execution.tool_path_blocked``: exact meshes, the target's own included, and the fixed bodies).
  The first free one is the grasp. Nothing here looks at the perceived frame but its depth (for visibility).
* ``'planarity'`` — the robot-side planner (``avplug_nodes.core.suction_grasp``) on the frame and a mask (the
  ground-truth mask unless one is given), with the episode's occupancy map and the scene's workcell for its
  approach and lift checks: what the node graph decides with.

The start-view sampler's rejection test (seed §4: "We also randomize the initial camera view by rejection sampling
until a non-graspable view is found") asks the same oracle the episode uses, through
``sim_bridge.robot_side.first_frame_judge``.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from avplug_nodes.core.stable_poses import collision_com
from avplug_nodes.core.suction_grasp import SuctionGraspParams, SuctionGraspPlanner
from avplug_nodes.core.types import GraspPlanResult, RGBDFrame, SuctionGrasp
from sim_bridge.dexnet_oracle import (OracleMatch, OracleParams, current_quality, grasps_in_world, match_grasps,
                                      oracle_grasps, robust_mask)
from sim_bridge.grasp_execution import GraspExecutionParams, SceneSurface, tool_path_blocked

ORACLES = ('dexnet3', 'planarity')
MAX_PATH_CHECKS = 64  # available grasps whose tool path is checked, best first, before answering no_grasp


class SimGraspOracle:
    """The simulator's graspability decision over a ``SimWorld`` (module docstring)."""

    def __init__(self, world, kind: str = 'dexnet3', planarity: SuctionGraspParams = SuctionGraspParams(),
                 dexnet: OracleParams = OracleParams(), execution: Optional[GraspExecutionParams] = None):
        if kind not in ORACLES:
            raise ValueError(f'oracle must be one of {", ".join(ORACLES)}, got {kind!r}')
        self.world = world
        self.kind = kind
        self.planner = SuctionGraspPlanner(planarity)
        self.dexnet = dexnet
        self.execution = execution or world.grasp_params
        self._grasps = None
        self._surface = SceneSurface(world.scene, self.execution)
        self._q_key, self._q = None, None
        if kind == 'dexnet3':
            t = world.scene.target
            self._grasps = oracle_grasps(t.mesh, t.mass_kg, collision_com(t.mesh), dexnet)

    @property
    def quality_threshold(self) -> float:
        return float(self.dexnet.quality_threshold if self.kind == 'dexnet3' else self.planner.params.quality_threshold)

    @property
    def uses_map(self) -> bool:
        """Whether ``plan`` reads the occupancy map (the planarity planner's map checks)."""
        return self.kind == 'planarity' and self.planner.params.check_map

    def plan(self, frame: RGBDFrame, mask: Optional[np.ndarray] = None,
             rng: Optional[np.random.Generator] = None, occupancy=None) -> GraspPlanResult:
        """The best grasp from ``frame``'s view (status 'ok' | 'no_grasp' | 'not_visible'); ``occupancy``: the
        episode's map, for the planarity planner's map checks (the Dex-Net 3.0 oracle checks the true scene)."""
        if self.kind == 'planarity':
            m = frame.target_mask_gt if mask is None else mask
            return self.planner.plan(frame.depth_m, m, frame.intrinsics, frame.T_world_camera, rng=rng,
                                     occupancy=occupancy)
        scene = self.world.scene
        match = self.match(frame)
        n = len(self._grasps)
        visible = int(match.visible.sum())
        thr = self.quality_threshold
        if visible == 0:
            return GraspPlanResult('not_visible', None, {'not_visible': n}, n, thr)
        rejections = {'not_visible': n - visible,
                      'approach_angle': int((match.visible & ~match.aligned).sum()),
                      'low_quality': int((match.visible & match.aligned & ~match.robust).sum())}
        candidates = match.suction_grasps()
        blocked = 0
        surface = self.surface
        for g in candidates[:MAX_PATH_CHECKS]:
            if tool_path_blocked(scene, g, frame.T_world_camera, self.execution, surface) is None:
                rejections['collision'] = blocked
                rejections['outranked'] = len(candidates) - blocked - 1
                return GraspPlanResult('ok', g, {k: v for k, v in rejections.items() if v}, n, thr)
            blocked += 1
        rejections['collision'] = blocked
        best = None
        if candidates:
            c = candidates[0]
            best = SuctionGrasp(c.contact_world, c.approach_world, c.quality, False, c.normal_angle_deg)
        return GraspPlanResult('no_grasp', best, {k: v for k, v in rejections.items() if v}, n, thr)

    def match(self, frame: RGBDFrame) -> OracleMatch:
        """The Dex-Net 3.0 oracle's precomputed grasps matched to ``frame``'s view in the target's true pose (visible,
        aligned within psi, robust), before the tool-path check (``dexnet3`` only)."""
        if self.kind != 'dexnet3':
            raise ValueError('match() is the dexnet3 oracle\'s; the planarity planner has no precomputed grasps')
        T_obj = self.world.scene.object_pose(self.world.scene.target)
        return match_grasps(self._grasps, T_obj, frame.T_world_camera, frame.depth_m, frame.intrinsics, self.dexnet,
                            quality=self._quality_for(T_obj))

    def robust_grasps_world(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The precomputed grasps that seal and reach the quality threshold in the target's current pose, whatever
        the view (``dexnet3`` only): (contacts M x 3, approaches M x 3 unit, into the surface; world frame, metres;
        qualities M), best quality first. A grasp is available from a view only if it is among these."""
        if self.kind != 'dexnet3':
            raise ValueError('robust_grasps_world() is the dexnet3 oracle\'s; the planarity planner has no precomputed '
                             'grasps')
        T_obj = self.world.scene.object_pose(self.world.scene.target)
        quality = self._quality_for(T_obj)[0]
        idx = np.flatnonzero(robust_mask(self._grasps, quality, self.dexnet))
        idx = idx[np.argsort(-quality[idx], kind='stable')]
        contacts, approaches = grasps_in_world(self._grasps, T_obj)
        return contacts[idx], approaches[idx], quality[idx]

    @property
    def surface(self) -> SceneSurface:
        """The true scene's exact surfaces the tool-path check tests (``grasp_execution.tool_path_blocked``)."""
        if self._surface.scene is not self.world.scene:  # the world was rebuilt
            self._surface = SceneSurface(self.world.scene, self.execution)
        return self._surface

    def _quality_for(self, T_world_object: np.ndarray):
        """The grasps' quality for the target's current gravity direction (cached: it only changes when the target
        moves, i.e. after a grasp)."""
        key = np.round(np.asarray(T_world_object)[:3, :3], 9).tobytes()
        if self._q_key != key:
            self._q_key = key
            self._q = current_quality(self._grasps, T_world_object, self.dexnet)
        return self._q

    def is_graspable(self, frame: RGBDFrame) -> bool:
        """``plan(frame)`` is 'ok' from the frame alone: the ground-truth mask and no map (for the Dex-Net 3.0
        oracle, exactly the episode's test; the planarity planner as the graph judges: ``first_frame_judge``)."""
        return self.plan(frame).status == 'ok'
