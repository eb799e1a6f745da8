"""`avplug-bench grasp`: suction grasp planning on a 640x480 frame with 1000 candidates.

The frame comes from ``sim_bridge.world.SimWorld`` (tabletop scene, tier, seed, ``--target``; a view from which the
planner finds a grasp, see ``_frame``) when that module is importable, else from ``SyntheticScene``: a small open3d
RaycastingScene (worksurface, red bulb, distractors) rendered here. The planner is warmed up once (numba compile /
cache load), then timed ``--repeats`` times on the same frame with the same seed. Last stdout line:
``{"plan_ms_median": ..., "candidates": 1000, ...}``.

``--sensing realistic`` times what a robot's planner does with a noisy camera, as the rollouts' ``--sensing
realistic`` plans: the frame from the structured-light sensor model (noise, quantization, holes; seeded), the HSV
detector's mask instead of the ground truth, and the planner configured for that sensor
(``sim_bridge.robot_side.robot_grasp_params``: the near limit, the ring's noise discount, the pixel normals' noise
allowance), which passes more candidates to the sweeps than exact depth does.

``SyntheticScene`` is also the renderer of the perception tests: RGB with Lambert + Phong shading (specular
highlights), depth (optical-frame z, metres, NaN = no return) and the ground-truth target mask.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Optional

import numpy as np

from avplug_msgs_py.camera_model import CameraIntrinsics
from avplug_nodes.core.sphere import look_at_pose
from avplug_nodes.core.types import RGBDFrame
from sim_bridge.bench.rollouts import DEFAULT_TARGET, TARGETS

DEFAULT_INTRINSICS = CameraIntrinsics(640, 480, 554.3, 554.3, 319.5, 239.5)  # ~60 deg horizontal FOV


class SyntheticScene:
    """Triangle meshes with flat colours, ray cast by open3d; ``render`` gives an RGBDFrame with the target's mask.

    Meshes are open3d legacy TriangleMesh objects in the world frame (metres). Colours are RGB 0..255 albedos.
    """

    def __init__(self):
        from sim_bridge.open3d_import import o3d

        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        self._albedo: list[np.ndarray] = []
        self._is_target: list[bool] = []

    def add_mesh(self, mesh, albedo_rgb, is_target: bool = False) -> int:
        mesh.compute_triangle_normals()
        gid = self._scene.add_triangles(self._o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        while len(self._albedo) <= gid:
            self._albedo.append(np.zeros(3))
            self._is_target.append(False)
        self._albedo[gid] = np.asarray(albedo_rgb, dtype=np.float64)
        self._is_target[gid] = bool(is_target)
        return gid

    # convenience primitives (world frame, metres)
    def add_box(self, size_xyz, center_xyz, albedo_rgb, is_target: bool = False, rotation=None) -> int:
        o3d = self._o3d
        m = o3d.geometry.TriangleMesh.create_box(*size_xyz)
        m.translate(-0.5 * np.asarray(size_xyz, dtype=np.float64))
        if rotation is not None:
            m.rotate(np.asarray(rotation, dtype=np.float64), center=np.zeros(3))
        m.translate(np.asarray(center_xyz, dtype=np.float64))
        return self.add_mesh(m, albedo_rgb, is_target)

    def add_cylinder(self, radius_m: float, height_m: float, center_xyz, albedo_rgb, is_target: bool = False,
                     rotation=None, resolution: int = 96) -> int:
        o3d = self._o3d
        m = o3d.geometry.TriangleMesh.create_cylinder(radius=radius_m, height=height_m, resolution=resolution)
        if rotation is not None:
            m.rotate(np.asarray(rotation, dtype=np.float64), center=np.zeros(3))
        m.translate(np.asarray(center_xyz, dtype=np.float64))
        return self.add_mesh(m, albedo_rgb, is_target)

    def add_sphere(self, radius_m: float, center_xyz, albedo_rgb, is_target: bool = False,
                   resolution: int = 60) -> int:
        m = self._o3d.geometry.TriangleMesh.create_sphere(radius=radius_m, resolution=resolution)
        m.translate(np.asarray(center_xyz, dtype=np.float64))
        return self.add_mesh(m, albedo_rgb, is_target)

    def add_bulb(self, base_xyz, albedo_rgb=(200, 25, 30), is_target: bool = True) -> list[int]:
        """A lying-down A19-like bulb (FACTS: 60 mm wide, ~110 mm long, E26 base 26 mm): sphere + neck cylinder."""
        b = np.asarray(base_xyz, dtype=np.float64)
        ids = [self.add_sphere(0.03, b + [0.0, 0.0, 0.03], albedo_rgb, is_target)]
        rot_y = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # cylinder axis z -> x
        ids.append(self.add_cylinder(0.013, 0.05, b + [0.045, 0.0, 0.03], albedo_rgb, is_target, rotation=rot_y))
        return ids

    def render(self, T_world_camera: np.ndarray, intrinsics: CameraIntrinsics = DEFAULT_INTRINSICS,
               light_dir_world=(0.3, -0.2, 1.0), ambient: float = 0.35, diffuse: float = 0.65,
               specular: float = 0.0, shininess: float = 40.0, gain: float = 1.0,
               noise_rgb: float = 0.0, rng: Optional[np.random.Generator] = None, stamp_ns: int = 0) -> RGBDFrame:
        """Ray cast one frame. ``gain`` scales brightness (clipped to 255); ``specular`` > 0 adds Phong highlights
        (white); ``noise_rgb`` adds Gaussian colour noise (std, 0..255 units) drawn from ``rng``."""
        o3d = self._o3d
        T = np.asarray(T_world_camera, dtype=np.float64)
        dirs = intrinsics.pixel_rays().reshape(-1, 3).astype(np.float64) @ T[:3, :3].T  # z = 1 in the camera frame
        rays = np.concatenate([np.broadcast_to(T[:3, 3], dirs.shape), dirs], axis=1).astype(np.float32)
        ans = self._scene.cast_rays(o3d.core.Tensor(rays))
        t_hit = ans['t_hit'].numpy()
        gid = ans['geometry_ids'].numpy().astype(np.int64)
        normals = ans['primitive_normals'].numpy().astype(np.float64)
        hit = np.isfinite(t_hit)
        depth = np.where(hit, t_hit, np.nan).astype(np.float32)  # |d_z| = 1, so t is the optical-frame z
        albedo = np.zeros((gid.size, 3))
        is_target = np.zeros(gid.size, dtype=bool)
        if self._albedo:
            table = np.stack(self._albedo)
            safe = np.where(hit, gid, 0)
            albedo = np.where(hit[:, None], table[safe], 0.0)
            is_target = hit & np.asarray(self._is_target)[safe]
        view = -dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        normals *= np.where((normals * view).sum(axis=1) < 0, -1.0, 1.0)[:, None]  # face the camera
        light = np.asarray(light_dir_world, dtype=np.float64)
        light = light / np.linalg.norm(light)
        lambert = np.clip(normals @ light, 0.0, None)
        color = albedo * (ambient + diffuse * lambert)[:, None]
        if specular > 0:
            refl = 2.0 * (normals @ light)[:, None] * normals - light
            spec = np.clip((refl * view).sum(axis=1), 0.0, None) ** shininess
            color += 255.0 * specular * (spec * hit)[:, None]
        color *= gain
        if noise_rgb > 0:
            rng = np.random.default_rng(0) if rng is None else rng
            color += rng.normal(0.0, noise_rgb, color.shape)
        rgb = np.clip(np.rint(color), 0, 255).astype(np.uint8).reshape(intrinsics.height, intrinsics.width, 3)
        return RGBDFrame(rgb=rgb, depth_m=depth.reshape(intrinsics.height, intrinsics.width), intrinsics=intrinsics,
                         T_world_camera=T, stamp_ns=stamp_ns,
                         target_mask_gt=is_target.reshape(intrinsics.height, intrinsics.width))


def tabletop_scene() -> SyntheticScene:
    """Worksurface (0.4 m square, top at z = 0), the red bulb and a few non-red distractors."""
    s = SyntheticScene()
    s.add_box((0.4, 0.4, 0.02), (0.0, 0.0, -0.01), (150, 150, 140))
    s.add_bulb((0.0, 0.0, 0.0))
    s.add_cylinder(0.019, 0.25, (-0.09, 0.06, 0.125), (40, 60, 170))  # flashlight barrel, upright
    s.add_box((0.1, 0.068, 0.25), (0.1, 0.1, 0.125), (230, 230, 225))  # spray bottle footprint
    s.add_cylinder(0.008, 0.12, (0.05, -0.1, 0.06), (240, 240, 200))  # spiral-bulb-sized tube
    return s


VIEWS_TRIED = 64  # seeded camera positions on V tried for the SimWorld frame
MIN_TARGET_PX = 1500  # a frame "shows the target well" from this many target pixels
EARLIER_VIEWS = 3  # views before the timed one whose frames go into the multi-view map (an episode's map)


def _frame(args, finds_grasp=None, detect=None) -> tuple[RGBDFrame, str, list[RGBDFrame]]:
    """(the timed frame, its source, up to ``EARLIER_VIEWS`` frames rendered before it): from SimWorld (tabletop,
    ``--tier``, ``--seed``, ``--target``, ``--sensing``), the first of ``VIEWS_TRIED`` seeded views of V that look at
    the target's centre, show at least ``MIN_TARGET_PX`` target pixels (in ``detect(frame)``'s mask; None: the
    ground truth) and from which ``finds_grasp(frame)`` holds (the cloud planner finds a
    grasp: then candidates pass the normal-angle test and reach the sweep and lift checks, the work the timing is
    about; a frame where nearly every candidate fails at the angle test times only that); else the view showing
    the most target; else the synthetic open3d frame. The earlier frames are the views tried just before it (the
    synthetic frame: two other views of its scene)."""
    try:
        from sim_bridge.world import SceneConfig, SimWorld  # noqa: WPS433 (optional: written in parallel)
    except ImportError:
        SimWorld = None
    mask_of = detect or (lambda frame: frame.target_mask_gt)
    if args.sensing != 'ideal' and (SimWorld is None or args.synthetic):
        raise RuntimeError(f'--sensing {args.sensing} needs the SimWorld frame (sim_bridge.world did not import)')
    if SimWorld is not None and not args.synthetic:
        from avplug_nodes.core.sphere import View

        world = SimWorld(SceneConfig(scene='tabletop', tier=args.tier, seed=args.seed, target=args.target,
                                     sensing=args.sensing))
        try:
            centre_m = world.target_centre_m()
            rng = np.random.default_rng(args.seed)
            best, best_visible, chosen = None, 0, None
            rendered: list[RGBDFrame] = []
            for p in world.sphere.sample_positions(rng, VIEWS_TRIED):
                frame = world.render(View.from_arrays(p, centre_m))
                rendered.append(frame)
                visible = int(mask_of(frame).sum())
                if best is None or visible > best_visible:
                    best, best_visible = frame, visible
                if visible >= MIN_TARGET_PX and (finds_grasp is None or finds_grasp(frame)):
                    chosen = frame
                    break
        finally:
            world.close()
        source = f'SimWorld tabletop tier {args.tier} seed {args.seed}' + (
            '' if args.target == DEFAULT_TARGET else f' target {args.target}') + (
            '' if args.sensing == 'ideal' else f' sensing {args.sensing}')
        if chosen is not None:
            return chosen, source, rendered[:-1][-EARLIER_VIEWS:]
        if best is not None and best_visible > 0:
            print(f'no view of {VIEWS_TRIED} offers a grasp; timing the one that shows the most target',
                  file=sys.stderr)
            return best, source + ' (no grasp from any view tried)', [f for f in rendered if f is not best][
                -EARLIER_VIEWS:]
        print('no SimWorld view shows the target; falling back to the synthetic frame', file=sys.stderr)
    scene = tabletop_scene()
    T = look_at_pose(np.array([0.12, -0.05, 0.45]), np.array([0.0, 0.0, 0.03]))
    earlier = [scene.render(look_at_pose(np.array(p), np.array([0.0, 0.0, 0.03])))
               for p in ((-0.3, 0.1, 0.4), (0.1, 0.35, 0.35))]
    return scene.render(T), 'synthetic open3d tabletop', earlier


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--candidates', type=int, default=1000, help='grasp candidates per plan (default 1000)')
    parser.add_argument('--repeats', type=int, default=30, help='timed plans (default 30)')
    parser.add_argument('--tier', type=int, default=1, choices=(1, 2, 3), help='SimWorld tier (default 1)')
    parser.add_argument('--seed', type=int, default=0, help='scene and sampling seed (default 0)')
    parser.add_argument('--synthetic', action='store_true', help='use the synthetic open3d frame even if SimWorld exists')
    parser.add_argument('--target', default=DEFAULT_TARGET, choices=TARGETS,
                        help=f"the scene's known target (default {DEFAULT_TARGET})")
    parser.add_argument('--sensing', default='ideal', choices=('ideal', 'realistic'),
                        help='ideal: exact depth, the ground-truth mask; realistic: the structured-light sensor model, '
                             'the HSV detector and the planner configured for that sensor (as rollouts --sensing '
                             'realistic)')


def _timed_plans(planner, frame, mask, seed: int, repeats: int, occupancy=None):
    """(last result, plan times ms) of ``repeats`` plans after one warm-up (numba compile or cache load)."""
    def plan():
        return planner.plan(frame.depth_m, mask, frame.intrinsics, frame.T_world_camera,
                            np.random.default_rng(seed), occupancy=occupancy)

    result = plan()
    times_ms = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = plan()
        times_ms.append(1e3 * (time.perf_counter() - t0))
    return result, times_ms


def main(args) -> int:
    import dataclasses

    from avplug_msgs_py.camera_model import depth_to_world_points
    from avplug_nodes.core.occupancy_map import MapParams, make_map
    from avplug_nodes.core.suction_grasp import SuctionGraspPlanner
    from sim_bridge.robot_side import robot_grasp_params, target_detector

    if args.candidates < 1 or args.repeats < 1:
        print('avplug-bench grasp: --candidates and --repeats must be >= 1', file=sys.stderr)
        return 2
    if args.sensing != 'ideal' and args.synthetic:
        print(f'avplug-bench grasp: --sensing {args.sensing} needs the SimWorld frame, not --synthetic (the synthetic '
              'frame has no sensor model)', file=sys.stderr)
        return 2
    # the planner as the rollouts configure it for this sensor; the 'cloud' cases know no workcell
    grasp = robot_grasp_params('tabletop', args.sensing, {'num_candidates': args.candidates})
    cloud_params = dataclasses.replace(grasp, workcell='none')
    detect = target_detector('hsv' if args.sensing == 'realistic' else 'ground_truth')
    probe = SuctionGraspPlanner(cloud_params)  # one planner for every view

    def finds_grasp(frame) -> bool:
        return probe.plan(frame.depth_m, detect(frame), frame.intrinsics, frame.T_world_camera,
                          np.random.default_rng(args.seed)).status == 'ok'

    frame, source, earlier = _frame(args, finds_grasp, detect)
    mask = detect(frame)
    h, w = frame.depth_m.shape
    print(f'frame: {source}, {w}x{h}, target pixels {int(mask.sum())}')
    # the cloud alone (the planner as it was), then the cloud + the map of this frame at 1 cm + the workcell
    # (issue 12), timed side by side in one run
    occ = make_map(dataclasses.replace(MapParams(), resolution_m=0.01))
    occ.insert_scan(depth_to_world_points(frame.depth_m, frame.intrinsics, frame.T_world_camera),
                    frame.T_world_camera[:3, 3])
    # and the map check with the half-voxel allowance for every voxel (map_exact_where_unseen off: what the
    # current cloud's voxel test costs, on a map of this frame alone)
    # then an episode's map: this frame and the views before it, where voxels this frame does not hold exist, with
    # and without the test of whether this frame sees through them (map_see_through)
    views = make_map(dataclasses.replace(MapParams(), resolution_m=0.01))
    for f in [*earlier, frame]:
        views.insert_scan(depth_to_world_points(f.depth_m, f.intrinsics, f.T_world_camera), f.T_world_camera[:3, 3])
    cases = (('cloud', cloud_params, None, ''),
             ('cloud+map+workcell', grasp, occ, '_map'),
             ('cloud+map+workcell, map_exact_where_unseen off',
              dataclasses.replace(grasp, map_exact_where_unseen=False), occ, '_map_unseen_off'),
             (f'cloud+map of {len(earlier) + 1} views+workcell', grasp, views, '_map_views'),
             (f'cloud+map of {len(earlier) + 1} views+workcell, map_see_through off',
              dataclasses.replace(grasp, map_see_through=False), views, '_map_views_see_through_off'))
    out = {'candidates': args.candidates, 'frame': source, 'sensing': args.sensing, 'target': args.target,
           'width': w, 'height': h, 'repeats': args.repeats, 'map_views': len(earlier) + 1}
    for name, params, occupancy, key in cases:
        result, times_ms = _timed_plans(SuctionGraspPlanner(params), frame, mask, args.seed, args.repeats, occupancy)
        med = float(np.median(times_ms))
        print(f'{name}: status {result.status}, candidates {result.num_candidates}, '
              f'quality {result.best.quality if result.best else float("nan"):.3f}, rejections {result.rejections}')
        print(f'{name}: plan time over {args.repeats} runs: median {med:.2f} ms, min {min(times_ms):.2f}, '
              f'max {max(times_ms):.2f}')
        out.update({f'plan_ms_median{key}': round(med, 3), f'plan_ms_min{key}': round(min(times_ms), 3),
                    f'status{key}': result.status})
    print(json.dumps(out))
    return 0
