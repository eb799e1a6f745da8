"""scripts/arm_link_clearance.py: a capsule along the Fetch arm's skeleton against the scene's bodies."""
from __future__ import annotations

import json

import numpy as np

from bench_scripts import load_script


def _frames_with_forearm(p_elbow: np.ndarray, p_wrist: np.ndarray) -> dict:
    """FetchArm.forward_kinematics-shaped link frames whose only non-degenerate segment is the forearm (elbow ->
    wrist); the upper arm and the wrist are 1 mm stubs at its ends."""
    origins = {'shoulder_lift_link': p_elbow + [0.0, 0.0, 0.001], 'elbow_flex_link': p_elbow,
               'wrist_flex_link': p_wrist, 'gripper_link': p_wrist + [0.0, 0.0, 0.001]}
    frames = {}
    for link, origin in origins.items():
        frames[link] = np.eye(4)
        frames[link][:3, 3] = origin
    return frames


def test_a_forearm_through_the_target_touches_it_and_one_clear_of_the_scene_touches_nothing():
    from sim_bridge.bench.rollouts import rollout_seed
    from sim_bridge.world import SceneConfig, SimWorld

    script = load_script('arm_link_clearance')
    world = SimWorld(SceneConfig('counter', 1, rollout_seed(0, 'counter', 1, 0), target='mug', arm_mode='fetch'))
    try:
        centre = world.target_centre_m()
        through = _frames_with_forearm(centre + [0.1, 0.0, 0.0], centre - [0.1, 0.0, 0.0])
        assert ('forearm', 'target') in script.links_in_scene(world, through, 0.0)
        clear = _frames_with_forearm(np.array([0.6, 0.0, 0.3]), np.array([0.6, 0.2, 0.3]))  # beyond the counter
        assert script.links_in_scene(world, clear, 0.0) == []
        assert ('forearm', 'counter') in script.links_in_scene(world, clear, 0.45)  # 0.42 m from the counter
    finally:
        world.close()


def test_the_script_reports_reachable_poses_per_scene_and_per_radius(capsys):
    script = load_script('arm_link_clearance')
    assert script.main(['--scene', 'counter', '--scenes', '1', '--stride', '40', '--radii', '0']) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    per_scene, (summary,) = lines[:-1], lines[-1:]
    assert [(d['tier'], d['index']) for d in per_scene] == [(1, 0), (2, 0), (3, 0)]
    assert summary['reachable_poses'] == sum(d['reachable_poses'] for d in per_scene) > 0
    assert summary['poses_with_a_link_in_the_scene'] == sum(d['poses_with_a_link_in_the_scene']['0.0']
                                                            for d in per_scene)
