"""``SimWorld``: the simulator facade the sim_bridge node and the in-process benchmark use (ROS-free).

One world = one settled pybullet scene (``scene.Scene``), the ray-casting wrist camera (``camera.RaycastCamera``),
the view sphere of the scene (``avplug_nodes.core.sphere.SCENE_SPHERES``), and the arm: ``arm_mode='floating'`` (the
seed's floating camera + suction tool: any pose on V is reachable) or ``'fetch'`` (``sim_bridge.arm.FetchArm`` IK;
an unreachable pose is refused, the camera never teleports).

Frames and units: world (origin at the worksurface centre, z up, metres), camera poses are the optical frame's
T_world_camera. Frames get a simulated clock stamp: 1/15 s per rendered frame from 1 s (so same config -> same
stamps). ``move_to`` accepts a view on V: |p| within 5 mm of the radius, theta / phi inside the limits, the look-at
point on the worksurface (|x|, |y| <= 0.2 m, z = 0 within 1 mm), the camera not inside a fixed body or object.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import pybullet as pb
import trimesh

from avplug_nodes.core.sphere import SCENE_SPHERES, View, ViewSphere
from avplug_nodes.core.types import RGBDFrame, SuctionGrasp
from sim_bridge import objects as objlib
from sim_bridge.camera import DEFAULT_INTRINSICS, RaycastCamera
from sim_bridge.grasp_execution import GraspExecutionParams, GraspExecutionResult, execute_grasp
from sim_bridge.scene import (ObjectRequest, Scene, SceneCheckpoint, SceneConfig,  # noqa: F401  (SceneConfig re-exported)
                              check_target)
from sim_bridge.sensing import SensingModel

FRAME_PERIOD_NS = 1_000_000_000 // 15  # Primesense Carmine at 15 Hz
FIRST_STAMP_NS = 1_000_000_000
RADIUS_TOL_M = 5e-3
LOOK_AT_Z_TOL_M = 1e-3
CAMERA_CLEARANCE_M = 0.02  # radius of the probe sphere that must be free around the camera
# the floating tool's /joint_states: the view state (p, c) of the seed's §3.1
FLOATING_JOINT_NAMES = ('view_px', 'view_py', 'view_pz', 'view_cx', 'view_cy')


@dataclass
class MoveResult:
    """Answer of ``move_to``: ok, the reason of a refusal, and the arm's joint positions (None for the floating
    tool: its state is the view itself, see ``SimWorld.joint_state``)."""

    ok: bool
    reason: str = ''
    joint_positions: Optional[np.ndarray] = None


@dataclass(frozen=True)
class WorldCheckpoint:
    """``SimWorld.checkpoint``'s saved state."""

    scene: SceneCheckpoint
    view: View
    joint_positions: Optional[np.ndarray]
    stamp_ns: int
    noise_state: dict


class SimWorld:
    """Build + settle a scene from a ``SceneConfig``; render, move, sample the initial view, execute grasps."""

    def __init__(self, config: Optional[SceneConfig] = None, requests: Optional[list[ObjectRequest]] = None,
                 grasp_params: GraspExecutionParams = GraspExecutionParams()):
        self.config = config or SceneConfig()
        self.grasp_params = grasp_params
        self._explicit_requests = requests
        self._arm = None
        self.scene: Optional[Scene] = None
        self._build()

    # --- lifecycle -----------------------------------------------------------------------------------------------
    def _build(self) -> None:
        cfg = self.config
        requests, kind = self._explicit_requests, None
        if requests is None and cfg.scene_file:
            from sim_bridge.scene_file import load_scene_file

            kind, requests = load_scene_file(cfg.scene_file)
        self.scene = Scene(cfg, requests, scene_kind=kind or cfg.scene)
        self.sphere: ViewSphere = SCENE_SPHERES[self.scene.scene_kind]
        self.intrinsics = DEFAULT_INTRINSICS
        self.camera = RaycastCamera(self.intrinsics, depth_noise_std_m=cfg.depth_noise_std_m,
                                    sensing=SensingModel.for_scene(cfg.sensing, cfg.seed))
        self._camera_version = -1
        self._noise_rng = np.random.default_rng([cfg.seed, 7])
        self._stamp_ns = FIRST_STAMP_NS
        self._probe = pb.createMultiBody(0.0, pb.createCollisionShape(pb.GEOM_SPHERE, radius=CAMERA_CLEARANCE_M,
                                                                      physicsClientId=self.scene.client),
                                         -1, [0.0, 0.0, 50.0], physicsClientId=self.scene.client)
        self.joint_positions: Optional[np.ndarray] = None
        theta0 = 0.5 * (self.sphere.theta_min_deg + self.sphere.theta_max_deg)
        self.current_view = View.from_arrays(self.sphere.position(theta0, 0.5 * (self.sphere.phi_min_deg +
                                                                                 self.sphere.phi_max_deg)))
        if cfg.arm_mode == 'fetch':
            # the start pose must be reachable too; an unreachable default is reported by the first move_to
            self.joint_positions = self._solve_ik(self.current_view)[1]

    def reset(self, config: Optional[SceneConfig] = None) -> None:
        """Rebuild the scene (same config if None); the current view goes back to the default start view."""
        if config is not None:
            self.config = config
            self._explicit_requests = None
            self._arm = None
        if self.scene is not None:
            self.scene.close()
        self._build()

    def checkpoint(self) -> 'WorldCheckpoint':
        """Everything an episode changes — the physics state, the camera's view (and joints), the frame clock and
        the depth-noise stream — to ``restore`` later (the benchmark runs every policy from one settled scene)."""
        return WorldCheckpoint(self.scene.checkpoint(), self.current_view,
                               None if self.joint_positions is None else self.joint_positions.copy(),
                               self._stamp_ns, copy.deepcopy(self._noise_rng.bit_generator.state))

    def restore(self, checkpoint: 'WorldCheckpoint') -> None:
        """Back to ``checkpoint`` (``Scene.restore``: tools and suction constraints removed, poses restored)."""
        self.scene.restore(checkpoint.scene)
        self.current_view = checkpoint.view
        self.joint_positions = None if checkpoint.joint_positions is None else checkpoint.joint_positions.copy()
        self._stamp_ns = checkpoint.stamp_ns
        self._noise_rng.bit_generator.state = copy.deepcopy(checkpoint.noise_state)

    def close(self) -> None:
        if self.scene is not None:
            self.scene.close()
            self.scene = None

    def __enter__(self) -> 'SimWorld':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- scene queries ---------------------------------------------------------------------------------------------
    @property
    def target_mesh(self) -> trimesh.Trimesh:
        """The target's mesh in its object frame (z up, resting in its canonical pose at z = 0)."""
        return self.scene.target.mesh.copy()

    @property
    def target_name(self) -> str:
        return self.scene.target.name

    @property
    def object_names(self) -> list[str]:
        return self.scene.object_names

    def object_poses(self) -> dict[str, np.ndarray]:
        """name -> 4x4 T_world_object of every object (the target included)."""
        return self.scene.object_poses()

    def target_centre_m(self) -> np.ndarray:
        """The target mesh's centroid in the world frame (metres), in the target's current pose: where a camera
        that knows the truth would look (benchmark probes only; the planners never see it)."""
        pose = self.object_poses()[self.target_name]
        return pose[:3, :3] @ self.scene.target.mesh.centroid + pose[:3, 3]

    def scene_meshes(self) -> list[tuple[str, trimesh.Trimesh, tuple[int, int, int], bool]]:
        """(name, world-frame mesh, RGB, is_target) of every fixed body and object, in their current poses."""
        out = [(b.name, b.mesh_world, b.color_rgb, False) for b in self.scene.static_bodies]
        poses = self.scene.object_poses()
        for o in self.scene.objects:
            out.append((o.name, o.mesh.copy().apply_transform(poses[o.name]), o.color_rgb, o.is_target))
        return out

    # --- camera ----------------------------------------------------------------------------------------------------
    def _sync_camera(self) -> None:
        if self._camera_version == self.scene.version:
            return
        items = self.scene_meshes()
        target = next(i for i, it in enumerate(items) if it[3])
        self.camera.set_meshes([it[1] for it in items], [it[2] for it in items], target)
        self._camera_version = self.scene.version

    def render(self, view: Optional[View] = None) -> RGBDFrame:
        """RGB-D frame (with ``target_mask_gt``) from ``view`` (default: the current view). Does not move."""
        view = self.current_view if view is None else view
        self._sync_camera()
        T = view.pose()
        out = self.camera.render(T, self._noise_rng)
        stamp = self._stamp_ns
        self._stamp_ns += FRAME_PERIOD_NS
        return RGBDFrame(rgb=out.rgb, depth_m=out.depth_m, intrinsics=self.intrinsics, T_world_camera=T,
                         stamp_ns=stamp, target_mask_gt=out.target_mask)

    # --- motion ----------------------------------------------------------------------------------------------------
    def _arm_instance(self):
        if self._arm is None:
            from sim_bridge.arm import FetchArm  # lazy: the arm module is optional for the floating tool

            self._arm = FetchArm()
        return self._arm

    def _solve_ik(self, view: View) -> tuple[bool, Optional[np.ndarray], str]:
        try:
            arm = self._arm_instance()
        except ImportError as exc:
            return False, None, f'fetch arm unavailable: {exc}'
        res = arm.solve_camera_pose(view.pose())
        q = None if res.joint_positions is None else np.asarray(res.joint_positions, dtype=np.float64)
        return bool(res.ok), q, str(getattr(res, 'reason', '') or '')

    def check_view(self, view: View) -> str:
        """'' when the view is on V and the camera is in free space, else why not."""
        p, c = view.p, view.c
        if not (np.isfinite(p).all() and np.isfinite(c).all()):
            return 'view has non-finite coordinates'
        r = float(np.linalg.norm(p))
        if abs(r - self.sphere.radius_m) > RADIUS_TOL_M:
            return f'off V: |p| = {r:.4f} m, the sphere radius is {self.sphere.radius_m:.3f} m'
        if not bool(self.sphere.contains(p, tol_deg=1e-3)):
            theta, phi = view.angles_deg()
            s = self.sphere
            return (f'off V: theta {theta:.2f} deg, phi {phi:.2f} deg outside theta [{s.theta_min_deg:g}, '
                    f'{s.theta_max_deg:g}], phi [{s.phi_min_deg:g}, {s.phi_max_deg:g}]')
        if abs(c[2]) > LOOK_AT_Z_TOL_M or not bool(self.sphere.on_worksurface(c)):
            return f'look-at point ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) is not on the worksurface'
        client = self.scene.client
        pb.resetBasePositionAndOrientation(self._probe, p.tolist(), [0, 0, 0, 1], physicsClientId=client)
        bodies = [(b.body_id, b.name) for b in self.scene.static_bodies] + \
                 [(o.body_id, o.name) for o in self.scene.objects]
        hit = next((name for body, name in bodies
                    if pb.getClosestPoints(self._probe, body, 0.0, physicsClientId=client)), None)
        # park the probe far away again: it is a fixed body and must not touch anything the physics moves
        pb.resetBasePositionAndOrientation(self._probe, [0.0, 0.0, 50.0], [0, 0, 0, 1], physicsClientId=client)
        return f'camera pose collides with {hit}' if hit else ''

    def move_to(self, view: View) -> MoveResult:
        """Move the camera to ``view`` if it is on V, collision-free and (fetch mode) reachable."""
        reason = self.check_view(view)
        if reason:
            return MoveResult(False, reason, None)
        q = None
        if self.config.arm_mode == 'fetch':
            ok, q, why = self._solve_ik(view)
            if not ok:
                return MoveResult(False, f'unreachable: {why}' if why else 'unreachable', None)
            self.joint_positions = q
        self.current_view = view
        return MoveResult(True, '', q)

    def joint_state(self) -> tuple[tuple[str, ...], np.ndarray]:
        """(names, positions) for /joint_states: the Fetch joints, or the floating tool's view state (p, c_xy)."""
        if self.config.arm_mode == 'fetch' and self.joint_positions is not None:
            return tuple(self._arm_instance().joint_names), np.asarray(self.joint_positions, dtype=np.float64)
        v = self.current_view
        return FLOATING_JOINT_NAMES, np.array([*v.position, v.look_at[0], v.look_at[1]], dtype=np.float64)

    def sample_initial_view(self, is_graspable: Callable[[RGBDFrame], bool], rng: np.random.Generator,
                            max_tries: int = 500) -> View:
        """Rejection sampling (seed §4): p uniform by area on V, c uniform on the worksurface, until the view is
        feasible (``check_view`` and, fetch mode, IK) and ``is_graspable(frame)`` is False. Does not move; call
        ``move_to`` with the answer: the next ``render`` there gives that same frame (the noise stream is rewound).
        RuntimeError after ``max_tries`` draws."""
        h = self.sphere.worksurface_half_extent_m
        for _ in range(max_tries):
            p = self.sphere.sample_positions(rng, 1)[0]
            c = np.array([*rng.uniform(-h, h, 2), 0.0])
            view = View.from_arrays(p, c)
            if self.check_view(view):
                continue
            if self.config.arm_mode == 'fetch' and not self._solve_ik(view)[0]:
                continue
            noise_state = copy.deepcopy(self._noise_rng.bit_generator.state)
            if not is_graspable(self.render(view)):
                # the depth-noise stream goes back to before this frame, so the next render at this view (the
                # episode's first observation) is the very frame judged non-graspable, not another noise draw
                self._noise_rng.bit_generator.state = noise_state
                return view
        raise RuntimeError(f'no non-graspable feasible view found in {max_tries} draws')

    # --- grasping --------------------------------------------------------------------------------------------------
    def execute_grasp(self, grasp: SuctionGrasp) -> GraspExecutionResult:
        """Execute a suction grasp (see ``grasp_execution``). Changes the scene; ``reset`` for a new episode."""
        return execute_grasp(self.scene, grasp, self.grasp_params, self.current_view.pose())  # planned from here


def target_mesh(kind: str = objlib.TARGET_OBJECT) -> trimesh.Trimesh:
    """A built-in known target (default the A19 bulb; ``objects.TARGET_KINDS``), object frame; the same mesh
    SimWorld.target_mesh gives for a built-in scene with ``SceneConfig(target=kind)``."""
    return objlib.object_mesh(check_target(kind))
