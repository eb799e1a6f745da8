#!/usr/bin/env python3
"""Do the Fetch arm's links pass through the scene at the poses its IK accepts? (The IK checks no collisions.)

``sim_bridge.arm.FetchArm`` solves camera poses without collision checking, and ``SimWorld.move_to`` tests only the
camera's own body against the scene (the grasp planner and the executor test the tool). This script measures what
that leaves out: for the benchmark's first ``--scenes`` rollout scenes of each tier (``rollouts.rollout_seed``, seed
0), every (``--stride``-th) GridSearch lattice position in both of the solvable probe's aims (``rollouts.position_poses``), it solves
the IK as an episode's move would and, for each accepted configuration, tests three capsules along the arm's
skeleton against every body of the scene (the workcell: worksurface, wall, cabinet; and every object): the upper arm
(``shoulder_lift_link`` -> ``elbow_flex_link`` origins), the forearm (-> ``wrist_flex_link``) and the wrist (->
``gripper_link``), each with the radii of ``--radii`` (metres; 0 is the bare skeleton). The link radii are not in
``FACTS.md``: the radii are assumptions to bracket the answer, not the robot's geometry. Prints one JSON line per scene
and, last, one summary line per radius: reachable poses, poses with a link in the scene, and which link met what.

Usage: .venv/bin/python scripts/arm_link_clearance.py --scene counter --scenes 2 --radii 0 0.06
"""
from __future__ import annotations

import argparse
import collections
import json
import sys

import numpy as np

from avplug_nodes.tools.cli import int_at_least, one_line_error

# (segment, from link, to link): capsules between the links' origins (FetchArm.forward_kinematics' frames)
ARM_SEGMENTS = (('upper arm', 'shoulder_lift_link', 'elbow_flex_link'),
                ('forearm', 'elbow_flex_link', 'wrist_flex_link'),
                ('wrist', 'wrist_flex_link', 'gripper_link'))


def _z_to(direction: np.ndarray) -> list[float]:
    """Quaternion (x, y, z, w) turning +z onto the unit vector ``direction`` (a pybullet capsule's axis is its z)."""
    axis = np.cross([0.0, 0.0, 1.0], direction)
    s = float(np.linalg.norm(axis))
    if s < 1e-9:
        return [0.0, 0.0, 0.0, 1.0] if direction[2] > 0 else [1.0, 0.0, 0.0, 0.0]
    half = 0.5 * float(np.arctan2(s, direction[2]))
    return [*(axis / s * np.sin(half)), float(np.cos(half))]


def links_in_scene(world, frames: dict, radius_m: float) -> list[tuple[str, str]]:
    """(segment, body name) of every arm segment (a capsule of ``radius_m`` between two link origins of ``frames``,
    ``FetchArm.forward_kinematics``' {link name: 4 x 4 world frame}) that touches a body of ``world``'s scene."""
    import pybullet as pb

    client = world.scene.client
    bodies = [(b.body_id, b.name) for b in world.scene.static_bodies] + \
             [(o.body_id, o.name) for o in world.scene.objects]
    hits = []
    for name, a, b in ARM_SEGMENTS:
        p0, p1 = frames[a][:3, 3], frames[b][:3, 3]
        length = float(np.linalg.norm(p1 - p0))
        shape = pb.createCollisionShape(pb.GEOM_CAPSULE, radius=max(radius_m, 1e-4), height=length,
                                        physicsClientId=client)
        capsule = pb.createMultiBody(0, shape, basePosition=(0.5 * (p0 + p1)).tolist(),
                                     baseOrientation=_z_to((p1 - p0) / length), physicsClientId=client)
        try:
            hits += [(name, body_name) for body, body_name in bodies
                     if pb.getClosestPoints(capsule, body, 0.0, physicsClientId=client)]
        finally:
            pb.removeBody(capsule, physicsClientId=client)
            pb.removeCollisionShape(shape, physicsClientId=client)
    return hits


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = one_line_error('arm_link_clearance.py')  # a bad argument: one line, exit 2
    parser.add_argument('--scene', choices=('tabletop', 'counter'), default='counter')
    parser.add_argument('--scenes', type=int_at_least(1), default=2, help='rollout scenes per tier (index 0..N-1)')
    parser.add_argument('--stride', type=int_at_least(1), default=1, help='every N-th lattice position (default all)')
    parser.add_argument('--target', default='mug', help='the known target of the scenes (default mug)')
    parser.add_argument('--radii', type=float, nargs='+', default=[0.0, 0.06], help='capsule radii to test (m)')
    args = parser.parse_args(argv)
    if any(not np.isfinite(r) or r < 0 for r in args.radii):
        parser.error(f'argument --radii: must be finite and >= 0, got {args.radii}')
    from sim_bridge.objects import TARGET_KINDS

    if args.target not in TARGET_KINDS:
        parser.error(f"argument --target: invalid choice: {args.target!r} (choose from {', '.join(TARGET_KINDS)})")

    from avplug_nodes.core.grid_search import GridSearchPlanner
    from sim_bridge.arm import FetchArm
    from sim_bridge.bench.rollouts import position_poses, rollout_seed
    from sim_bridge.world import SceneConfig, SimWorld

    reachable = 0
    poses_hit = collections.Counter()
    what_hit: dict[float, collections.Counter] = {r: collections.Counter() for r in args.radii}
    for tier in (1, 2, 3):
        for index in range(args.scenes):
            world = SimWorld(SceneConfig(args.scene, tier, rollout_seed(0, args.scene, tier, index),
                                         target=args.target, arm_mode='fetch'))
            scene_reachable, scene_hit = 0, collections.Counter()
            try:
                arm, centre_m = FetchArm(), world.target_centre_m()  # the world's own arm: the default base pose
                for view in GridSearchPlanner(world.sphere).grid_views()[::args.stride]:
                    for pose in position_poses(view, centre_m, world.sphere):
                        move = world.move_to(pose)  # as an episode's move: on V, camera free, IK reaches it
                        if not move.ok:
                            continue
                        scene_reachable += 1
                        frames = arm.forward_kinematics(move.joint_positions)
                        for r in args.radii:
                            hits = links_in_scene(world, frames, r)
                            scene_hit[r] += bool(hits)
                            what_hit[r].update(f'{seg} / {body.rstrip("_0123456789")}' for seg, body in hits)
            finally:
                world.close()
            reachable += scene_reachable
            poses_hit.update(scene_hit)
            print(json.dumps({'scene': args.scene, 'tier': tier, 'index': index, 'reachable_poses': scene_reachable,
                              'poses_with_a_link_in_the_scene': {str(r): scene_hit[r] for r in args.radii}}),
                  flush=True)
    for r in args.radii:
        print(json.dumps({'radius_m': r, 'reachable_poses': reachable, 'poses_with_a_link_in_the_scene': poses_hit[r],
                          'links_and_bodies': dict(what_hit[r].most_common())}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
