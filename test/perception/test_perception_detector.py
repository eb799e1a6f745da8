"""HSV target detector and target_points_world: IoU against ground truth on rendered and synthetic frames."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from avplug_msgs_py.camera_model import CameraIntrinsics
from avplug_nodes.core.sphere import look_at_pose
from avplug_nodes.core.target_detection import HsvParams, HsvTargetDetector, target_points_world
from sim_bridge.bench.grasp_bench import tabletop_scene

RED = (200, 25, 30)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.fixture(scope='module')
def occluded_scene():
    s = tabletop_scene()
    s.add_box((0.03, 0.12, 0.08), (0.03, -0.06, 0.04), (60, 160, 60))  # green box in front of the bulb
    return s


VIEWS = [(0.12, -0.05, 0.45), (0.3, -0.3, 0.3), (0.0, -0.4, 0.25), (-0.3, 0.1, 0.4)]


@pytest.mark.parametrize('position', VIEWS)
def test_perception_detector_iou_on_occluded_rendered_frames(occluded_scene, position):
    T = look_at_pose(np.array(position), np.array([0.0, 0.0, 0.03]))
    unoccluded = tabletop_scene().render(T).target_mask_gt.sum()
    det = HsvTargetDetector(HsvParams())
    for specular, gain in ((0.0, 1.0), (0.8, 1.0), (0.8, 0.45), (0.8, 1.6)):
        frame = occluded_scene.render(T, specular=specular, shininess=10.0, gain=gain, noise_rgb=2.0,
                                      rng=np.random.default_rng(1))
        gt = frame.target_mask_gt
        assert 300 < gt.sum() < unoccluded  # the target is visible and partly occluded
        mask = det.detect(frame.rgb)
        assert mask.dtype == bool and mask.shape == gt.shape
        assert iou(mask, gt) >= 0.95, (position, specular, gain, iou(mask, gt))


def _synthetic_bulb_image(gain: float, highlight: bool, rng: np.random.Generator):
    """480x640 grey-green background, a red ellipse shaded from 25 % to 130 % across, an optional white highlight
    blob inside it, a blue occluding bar across it, sensor noise."""
    h, w = 480, 640
    vv, uu = np.mgrid[0:h, 0:w]
    ellipse = ((uu - 320) / 110.0) ** 2 + ((vv - 240) / 80.0) ** 2 <= 1.0
    bar = (uu >= 360) & (uu < 390)
    gt = ellipse & ~bar
    img = np.empty((h, w, 3))
    img[:] = (110, 120, 105)
    shade = 0.25 + 1.05 * (uu - 210) / 220.0  # dark on the left, over-exposed on the right
    img[ellipse] = np.asarray(RED, dtype=np.float64) * np.clip(shade[ellipse], 0.25, 1.3)[:, None]
    if highlight:
        spot = ((uu - 300) / 28.0) ** 2 + ((vv - 215) / 18.0) ** 2
        weight = np.clip(1.5 - spot, 0.0, 1.0)[..., None] * ellipse[..., None]
        img = img * (1 - weight) + 250.0 * weight  # desaturated, nearly white
    img[bar] = (40, 60, 170)
    img = img * gain + rng.normal(0.0, 2.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), gt


@pytest.mark.parametrize('gain', [0.4, 0.7, 1.0, 1.5])
@pytest.mark.parametrize('highlight', [False, True])
def test_perception_detector_iou_under_brightness_changes(gain, highlight):
    rgb, gt = _synthetic_bulb_image(gain, highlight, np.random.default_rng(3))
    if highlight:
        sat = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[..., 1]
        assert (gt & (sat < 60)).sum() > 500  # the highlight really is a desaturated hole in the colour
    mask = HsvTargetDetector(HsvParams()).detect(rgb)
    assert iou(mask, gt) >= 0.95, iou(mask, gt)


def test_perception_detector_rejects_non_red_and_small_blobs():
    rgb = np.zeros((120, 160, 3), np.uint8)
    rgb[:] = (120, 120, 120)
    rgb[10:40, 10:40] = (230, 200, 40)  # yellow
    rgb[50:80, 10:40] = (240, 240, 240)  # white
    rgb[5:9, 140:144] = RED  # 16 px red speck < min_area_px, far from any body: dropped
    rgb[50:100, 60:90] = (90, 10, 12)  # dark red body: kept
    rgb[70:74, 95:99] = RED  # a 16 px fragment 5 px beside the body (seen past an occluder): kept
    mask = HsvTargetDetector(HsvParams(min_area_px=30)).detect(rgb)
    expected = np.zeros(mask.shape, bool)
    expected[50:100, 60:90] = True
    expected[70:74, 95:99] = True
    assert iou(mask, expected) >= 0.95
    assert mask[70:74, 95:99].all()
    assert not mask[:, :45].any() and not mask[:20, 120:].any()


def test_perception_detector_bad_input():
    det = HsvTargetDetector()
    with pytest.raises(ValueError):
        det.detect(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError):
        det.detect(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(ValueError):
        HsvTargetDetector(HsvParams(hue_ranges=((170, 190),)))
    assert not det.detect(np.zeros((10, 10, 3), np.uint8)).any()


def test_perception_target_points_world_lie_on_the_bulb(occluded_scene):
    T = look_at_pose(np.array([0.12, -0.05, 0.45]), np.array([0.0, 0.0, 0.03]))
    frame = occluded_scene.render(T)
    depth = frame.depth_m.copy()
    depth[240, :] = np.nan  # a row without returns: skipped
    mask = frame.target_mask_gt
    pts = target_points_world(mask, depth, frame.intrinsics, frame.T_world_camera)
    assert pts.dtype == np.float32 and pts.shape == (int((mask & np.isfinite(depth)).sum()), 3)
    # every point is on the sphere (centre (0, 0, 0.03), r 30 mm), the neck's side (axis x, r 13 mm, x 20..70 mm)
    # or the neck's end cap (x = 70 mm); the meshes are faceted, hence the tolerance
    d_sphere = np.abs(np.linalg.norm(pts - [0.0, 0.0, 0.03], axis=1) - 0.03)
    radial = np.linalg.norm(pts[:, 1:] - [0.0, 0.03], axis=1)
    d_side = np.where((pts[:, 0] > 0.019) & (pts[:, 0] < 0.071), np.abs(radial - 0.013), np.inf)
    d_cap = np.where(radial < 0.0131, np.abs(pts[:, 0] - 0.07), np.inf)
    assert np.minimum(np.minimum(d_sphere, d_side), d_cap).max() < 1.5e-3
    intr = CameraIntrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
    assert target_points_world(np.zeros((3, 4), bool), np.ones((3, 4)), intr, np.eye(4)).shape == (0, 3)
    with pytest.raises(ValueError):
        target_points_world(np.zeros((3, 5), bool), np.ones((3, 4)), intr, np.eye(4))


@pytest.mark.parametrize('tier', [1, 3])
def test_perception_detector_iou_on_simworld_frames(tier):
    """The simulator's own frames (tabletop, clutter of the tier): IoU >= 0.95 wherever the target is visible."""
    from avplug_nodes.core.sphere import View
    from sim_bridge.world import SceneConfig, SimWorld

    world = SimWorld(SceneConfig(scene='tabletop', tier=tier, seed=1))
    try:
        det = HsvTargetDetector(HsvParams())
        rng = np.random.default_rng(tier)
        positions = world.sphere.sample_positions(rng, 12)
        evaluated = 0
        for p in positions:
            frame = world.render(View.from_arrays(p, (0.0, 0.0, 0.0)))
            gt = frame.target_mask_gt
            if gt.sum() < 200:
                continue  # hidden or a sliver at the image border: nothing to compare
            evaluated += 1
            assert iou(det.detect(frame.rgb), gt) >= 0.95, (tier, p.tolist())
        assert evaluated >= 3
    finally:
        world.close()
