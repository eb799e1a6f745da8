"""AVPLUG step 8, the graspability gain G (``core.graspability``): a box's large face outranks its edge, the gain's
components (psi, blocked and unknown approaches), the grasp views, and — switched off, or with the target fully
occluded — exactly the plans the planner gave before the gain existed (``graspability_scenarios``)."""
from __future__ import annotations

import numpy as np
import pytest

from avplug_nodes.core import graspability as gg
from avplug_nodes.core.sphere import SCENE_SPHERES, View, VisitedViews, look_at_pose
from avplug_nodes.core.suction_grasp import SuctionGraspParams
from avplug_nodes.core.view_planner import AvplugParams, AvplugPlanner
from graspability_scenarios import (BOX_EXTENTS, FIXTURE, SCENARIOS, STATUS_CODES, box_mesh, lying_box_pose,
                                    record_plans, run_scenario, solid_box_voxels, visible_box_points)
from planner_fakes import GridBuilder

TABLETOP = SCENE_SPHERES['tabletop']
PSI = SuctionGraspParams().max_normal_angle_deg
ON = AvplugParams(graspability_gain=True)
OFF = AvplugParams(graspability_gain=False)  # the seed's AVPLUG (steps 1-7)


@pytest.fixture(scope='module')
def mesh():
    return box_mesh()


@pytest.fixture(scope='module')
def gain_planner(mesh):
    return AvplugPlanner(TABLETOP, mesh, ON)


def view_through(point, direction, sphere=TABLETOP) -> View:
    """The view whose camera sits where the ray point + t direction meets V and whose optical axis passes through
    the point (c: where that axis meets the worksurface plane)."""
    x = np.asarray(point, dtype=np.float64)
    u = np.asarray(direction, dtype=np.float64)
    u = u / np.linalg.norm(u)
    b = x @ u
    p = x + u * (-b + np.sqrt(b * b - (x @ x - sphere.radius_m ** 2)))
    c = p + (x - p) * (p[2] / (p[2] - x[2]))
    c[2] = 0.0
    return View.from_arrays(p, c)


def tilted(normal, angle_deg, towards=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``normal`` turned by ``angle_deg`` towards ``towards`` (made perpendicular to it)."""
    n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    t = np.asarray(towards, dtype=np.float64)
    t = t - (t @ n) * n
    t /= np.linalg.norm(t)
    a = np.radians(angle_deg)
    return np.cos(a) * n + np.sin(a) * t


def axis_angle_deg(view: View, normal) -> float:
    """Angle between the view's approach (optical axis) and the inward surface normal -n."""
    n = np.asarray(normal, dtype=np.float64)
    return float(np.degrees(np.arccos(np.clip(view.optical_axis @ (-n / np.linalg.norm(n)), -1, 1))))


def box_face_normals(T_world_object) -> np.ndarray:
    """The six outward face normals of the posed box (world)."""
    R = np.asarray(T_world_object)[:3, :3]
    return np.concatenate([R.T, -R.T])


def box_scene(T_world_object, camera, keep=None):
    """The box posed by T in a free, fully seen workspace (support plane and box voxels occupied) and the box points a
    camera at ``camera`` sees."""
    g = GridBuilder(fill=0).plane(1)
    solid_box_voxels(g, T_world_object)
    pts = visible_box_points(box_mesh(T_world_object=T_world_object), np.asarray(camera), keep=keep)
    return g.build(), pts


def graspability_of(planner, occ, views, elements):
    sl = occ.support_plane_slice()
    P = np.array([v.p for v in views])
    C = np.array([v.c for v in views])
    return planner.graspability(occ, sl, P, C, elements)


# ------------------------------------------------------------------------------------------ (a) face over edge
@pytest.mark.parametrize('pose', ['lying', 'standing'])
def test_planner_graspability_ranks_a_view_facing_the_box_large_face_above_one_facing_its_edge(gain_planner, pose):
    if pose == 'lying':  # the 158 x 210 mm face up
        T = lying_box_pose(0.0, 0.0, 0.0)
        face_point, face_normal = np.array([0.0, 0.0, BOX_EXTENTS[1]]), np.array([0.0, 0.0, 1.0])
        face_tilt = tilted(face_normal, 8.0, towards=(1.0, 0.0, 0.0))
        # the long top edge on the +x side, seen half-way between the top and the +x face
        edge_point, edge_dir = np.array([BOX_EXTENTS[0] / 2, 0.0, BOX_EXTENTS[1]]), np.array([1.0, 0.0, 1.0])
        camera = TABLETOP.position(50.0, 20.0)
    else:  # standing on its 158 x 60 mm end: the large faces are vertical (normals +-y)
        T = np.eye(4)
        # low on the face, the axis descending 12 deg (< psi): it meets the worksurface on it
        face_point, face_normal = np.array([0.0, -BOX_EXTENTS[1] / 2, 0.03]), np.array([0.0, -1.0, 0.0])
        face_tilt = tilted(face_normal, 12.0)
        # the vertical edge between the -y face and the +x face, seen from half-way between them
        edge_point, edge_dir = np.array([BOX_EXTENTS[0] / 2, -BOX_EXTENTS[1] / 2, 0.05]), np.array([1.0, -1.0, 0.35])
        camera = TABLETOP.position(60.0, -80.0)
    occ, pts = box_scene(T, camera)
    planner = gain_planner
    cur = View.from_arrays(camera)
    planner.reset(cur)
    face = view_through(face_point, face_tilt)  # the grasp planner's condition: within psi
    edge = view_through(edge_point, edge_dir)
    for v in (face, edge):
        assert TABLETOP.contains(v.p[None])[0] and TABLETOP.on_worksurface(v.c[None, :2])[0]
    assert axis_angle_deg(face, face_normal) < PSI
    plan = planner.plan(occ, pts, cur, np.random.default_rng(0))
    assert plan.status == 'ok'
    elements, info = planner.surface_elements(occ.support_plane_slice(), np.zeros((0, 3)))
    assert info['graspability_observed_elements'] > 20 and info['registration_inlier_fraction'] > 0.9
    r = graspability_of(planner, occ, [face, edge], elements)
    assert r.gain[0] > 0.9  # the face offers far more than A_ref, all of it free
    assert r.gain[1] == 0.0  # both faces at the edge are ~45 deg off the approach
    # in the objective: alpha * (Delta I + lambda G) - (1 - alpha) L / (pi r), Delta I = 0 for both (all seen)
    P = np.array([face.p, edge.p])
    s = planner.objective(planner.params.graspability_weight * r.gain, P, cur)
    assert s[0] > s[1]
    # and the planner's own choice faces one of the box's faces within psi, with G > 0
    assert plan.info['chosen_graspability'] > 0.9
    best = plan.best
    assert min(axis_angle_deg(best, n) for n in box_face_normals(T)) < PSI


def test_planner_graspability_views_with_zero_delta_i_are_ranked(mesh):
    """All space known: without the gain only the step-6 target views at zero gain are left; with it the views
    from which the box top is graspable are ranked by G (no fallback)."""
    T = lying_box_pose(0.03, 0.0, 20.0)
    camera = TABLETOP.position(55.0, 0.0)
    occ, pts = box_scene(T, camera)
    cur = View.from_arrays(camera)
    off = AvplugPlanner(TABLETOP, mesh, OFF)
    off.reset(cur)
    p_off = off.plan(occ, pts, cur, np.random.default_rng(1))
    assert p_off.status == 'ok' and p_off.info['target_views_zero_gain']
    on = AvplugPlanner(TABLETOP, mesh, ON)
    on.reset(cur)
    p_on = on.plan(occ, pts, cur, np.random.default_rng(1))
    assert p_on.status == 'ok' and not p_on.info['target_views_zero_gain']
    G = p_on.info['ranked_graspability']
    assert np.all(p_on.gains == 0.0) and G[0] > 0.9 and np.all(G[:10] > 0)
    # a face of the box within psi (the travel term picks among views offering enough area: here the side nearest
    # the camera)
    assert min(axis_angle_deg(p_on.best, n) for n in box_face_normals(T)) < PSI
    np.testing.assert_array_equal(p_on.scores, np.sort(p_on.scores)[::-1][:len(p_on.scores)])


# ---------------------------------------------------------------------------------- (b) off: today's plans exactly
@pytest.fixture(scope='module')
def recorded():
    with np.load(FIXTURE) as d:
        return {k: d[k] for k in d.files}


def _assert_same_plans(a: dict, b: dict, exact: bool) -> None:
    assert sorted(a) == sorted(b)
    for k in sorted(a):
        if exact:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        else:  # the same views in the same order; scores to rounding
            np.testing.assert_allclose(a[k], b[k], rtol=0.0, atol=1e-12, err_msg=k)


def test_planner_graspability_is_on_by_default(recorded):
    """Issue 14: the gain won (fewer steps in 22 of 24 target x scene x tier configurations, less travel in 20,
    the same extraction; README), so it is the default; the default planner is the gain's planner exactly."""
    assert AvplugParams().graspability_gain is True
    default = record_plans(lambda sphere, mesh: AvplugPlanner(sphere, mesh))
    on = record_plans(lambda sphere, mesh: AvplugPlanner(sphere, mesh, ON))
    _assert_same_plans(default, on, exact=True)


def test_planner_graspability_switched_off_reproduces_the_plans_recorded_before_the_gain(recorded):
    off = record_plans(lambda sphere, mesh: AvplugPlanner(sphere, mesh, AvplugParams(graspability_gain=False)))
    _assert_same_plans(off, recorded, exact=False)
    # the scenarios cover the partial, remembered, fully-occluded, all-known and refused cases
    assert {STATUS_CODES[int(recorded[k])] for k in recorded if k.endswith('/status')} == {'ok', 'zero_gain'}


def test_planner_graspability_on_changes_the_plans_once_the_target_is_seen(recorded):
    on = record_plans(lambda sphere, mesh: AvplugPlanner(sphere, mesh, ON))
    differs = {k.split('/')[0] for k in recorded if k.endswith('/scores') and not np.array_equal(on[k], recorded[k])}
    assert {'bulb_partial', 'box_partial', 'counter_partial', 'all_known_with_target'} <= differs


# ------------------------------------------------------------------------------ (c) fully occluded: unchanged
@pytest.mark.parametrize('scenario', ['bulb_full', 'all_known_no_target'])
def test_planner_graspability_on_is_identical_to_off_when_the_target_is_fully_occluded(scenario):
    off = run_scenario(scenario, lambda sphere, mesh: AvplugPlanner(sphere, mesh, OFF))
    on = run_scenario(scenario, lambda sphere, mesh: AvplugPlanner(sphere, mesh, ON))
    assert len(on) == len(off) > 0
    for a, b in zip(on, off):
        assert a[0] == b[0]
        for x, y in zip(a[1:], b[1:]):
            np.testing.assert_array_equal(x, y)


def test_planner_graspability_on_box_scene_without_points_is_identical_to_off(mesh):
    T = lying_box_pose(0.0, 0.02, 30.0)
    g = solid_box_voxels(GridBuilder(fill=0).plane(1), T)
    g.box((-0.25, -0.09), (-0.15, 0.15), (0.0, 0.1), -1)  # somewhere a box could hide
    occ = g.build()
    cur = TABLETOP.view(40.0, 0.0)
    plans = []
    for params in (AvplugParams(), ON):
        pl = AvplugPlanner(TABLETOP, mesh, params)
        pl.reset(cur)
        plans.append([pl.plan(occ, np.zeros((0, 3)), cur, np.random.default_rng(3)) for _ in range(2)])
    for a, b in zip(*plans):
        assert a.status == b.status
        assert [(v.position, v.look_at) for v in a.views] == [(v.position, v.look_at) for v in b.views]
        np.testing.assert_array_equal(a.scores, b.scores)
        np.testing.assert_array_equal(a.gains, b.gains)


def test_planner_graspability_without_memory_forgets_the_points_like_the_planner(mesh):
    """remember_target_points=False: a frame without target points is the fully-occluded case, with or without the
    gain (the fine memory is dropped too)."""
    _, sphere, occ, cur, steps = SCENARIOS['box_partial']()
    plans = []
    for on in (False, True):
        pl = AvplugPlanner(sphere, mesh, AvplugParams(graspability_gain=on, remember_target_points=False))
        pl.reset(cur)
        seen = pl.plan(occ, steps[0], cur, np.random.default_rng(0))
        assert seen.info['case'] == 'partial'
        plans.append(pl.plan(occ, np.zeros((0, 3)), cur, np.random.default_rng(0)))
        assert len(pl._fine_points) == 0
    a, b = plans
    assert a.info['case'] == b.info['case'] == 'full' and a.status == b.status
    assert [(v.position, v.look_at) for v in a.views] == [(v.position, v.look_at) for v in b.views]
    np.testing.assert_array_equal(a.scores, b.scores)


# --------------------------------------------------------------------------------------- (d) the components
def one_element(x=(0.0, 0.0, 0.05), n=(0.0, 0.0, 1.0), area=1e-4) -> gg.SurfaceElements:
    return gg.SurfaceElements(np.array([x], dtype=np.float64), np.array([n], dtype=np.float64), np.array([area]),
                              np.ones(1), np.ones(1, dtype=bool))


def test_planner_graspability_components_psi_blocked_and_unknown(gain_planner):
    planner = gain_planner
    x = np.array([0.0, 0.0, 0.05])
    el = one_element(x)
    a_ref = planner.reference_area_m2()
    r_cup = SuctionGraspParams().cup_diameter_m / 2
    assert a_ref == pytest.approx(min(3 * np.pi * r_cup ** 2, planner.grasp_model.best_view_area_m2))
    free = GridBuilder(fill=0).plane(1).build()
    views = [view_through(x, tilted([0, 0, 1.0], a, towards=(1.0, 0.0, 0.0))) for a in (0.0, 10.0, 14.0, 16.0, 30.0)]
    g = graspability_of(planner, free, views, el).gain
    full = 1e-4 / a_ref
    np.testing.assert_allclose(g[:3], full)  # within psi: the whole area, free
    assert g[3] == 0.0 and g[4] == 0.0  # 16 and 30 deg off the approach: nothing
    top = views[0]
    # an occupied slab across the line of sight: nothing
    blocked = GridBuilder(fill=0).plane(1).box((-0.05, 0.05), (-0.05, 0.05), (0.20, 0.21), 1).build()
    assert graspability_of(planner, blocked, [top], el).gain[0] == 0.0
    # unknown voxels within the gripper length of the contact: the prior
    near = GridBuilder(fill=0).plane(1).box((-0.05, 0.05), (-0.05, 0.05), (0.12, 0.13), -1).build()
    prior = planner.params.graspability_unknown_prior
    assert graspability_of(planner, near, [top], el).gain[0] == pytest.approx(prior * full)
    # farther than the gripper length (0.255 m) from the contact: free space's answer
    far = GridBuilder(fill=0, z_top=0.5).plane(1).box((-0.05, 0.05), (-0.05, 0.05), (0.40, 0.41), -1).build()
    assert graspability_of(planner, far, [top], el).gain[0] == pytest.approx(full)
    # confidence scales the expected area; the potential area keeps it from counting as certain
    half = gg.SurfaceElements(el.points, el.normals, el.area_m2, np.array([0.5]), np.zeros(1, dtype=bool))
    assert graspability_of(planner, free, [top], half).gain[0] == pytest.approx(0.5 * full)
    # above A_ref only the certainty counts: G = 1 for a large free area, prior for a large unknown one
    big = one_element(x, area=10 * a_ref)
    assert graspability_of(planner, free, [top], big).gain[0] == pytest.approx(1.0)
    assert graspability_of(planner, near, [top], big).gain[0] == pytest.approx(prior)
    # aligned, but outside the FOV cone: nothing
    x_far = np.array([-0.15, 0.0, 0.05])
    side = View.from_arrays(TABLETOP.position(20.0, 0.0), (0.15, 0.0, 0.0))
    assert axis_angle_deg(side, [0, 0, 1.0]) < PSI
    to_x = (x_far - side.p) / np.linalg.norm(x_far - side.p)
    assert np.degrees(np.arccos(to_x @ side.optical_axis)) > planner.params.fov_cone_half_angle_deg
    assert graspability_of(planner, free, [side], one_element(x_far)).gain[0] == 0.0
    assert graspability_of(planner, free, [view_through(x_far, [0, 0, 1.0])], one_element(x_far)).gain[0] > 0


def test_planner_graspability_observed_planarity_face_edge_and_silhouette():
    gp = SuctionGraspParams()
    s = 0.003
    u = np.arange(-0.03, 0.03 + 1e-9, s)
    U, V = np.meshgrid(u, u)
    plate = np.stack([U.ravel(), V.ravel(), np.full(U.size, 0.05)], axis=1)
    cams = np.broadcast_to([0.0, 0.0, 0.6], plate.shape)
    from scipy.spatial import cKDTree

    el = gg.observed_elements(plate, cams, cKDTree(plate), 0.01, gp)
    assert len(el) > 10
    np.testing.assert_allclose(el.normals, np.broadcast_to([0, 0, 1.0], el.normals.shape), atol=1e-9)
    # the cells at the plate's border have a half disc: not counted; the counted area is the interior's
    assert np.all(np.abs(el.points[:, :2]).max(axis=1) < 0.03 - 0.3 * gp.cup_diameter_m / 2 + 0.01)
    assert 0.3 * 0.06 ** 2 < el.area_m2.sum() < 0.06 ** 2
    # a 90 deg edge: no element within a cup radius of it seals
    a = np.arange(0.0, 0.03 + 1e-9, s)
    A, B = np.meshgrid(a, u)
    top = np.stack([A.ravel(), B.ravel(), np.full(A.size, 0.05)], axis=1)
    side = np.stack([np.zeros(A.size), B.ravel(), 0.05 - A.ravel()], axis=1)
    wedge = np.unique(np.round(np.concatenate([top, side]), 6), axis=0)
    cams = np.broadcast_to([-0.4, 0.0, 0.45], wedge.shape)
    el = gg.observed_elements(wedge, cams, cKDTree(wedge), 0.006, gp)
    d_edge = np.hypot(el.points[:, 0], el.points[:, 2] - 0.05)
    assert len(el) > 0 and d_edge.min() > 0.5 * gp.cup_diameter_m / 2
    # normals point towards the camera
    assert np.all((el.normals * (cams[: len(el)] - el.points)).sum(axis=1) > 0)


def test_planner_graspability_observed_rings_discount_the_sensor_noise_as_the_grasp_planner_does():
    """A flat plate seen 0.75 m away by the realistic sensor (its axial noise along the rays, sigma 1.4 mm there):
    with the grasp planner's exact-sensor settings few of its rings seal (measured over seeds 0-4: at most 14 % of
    the noiseless plate's), as the noise alone is more than q = 0.75's 1 mm; with the sensor's noise model
    (NOISY_SENSOR_GRASP_PARAMS, as the grasp planner gets it) three to four times as many (41-55 %: a ring of ~15
    points still scatters around the discounted mean), while a 90 deg edge seen with the same noise still does
    not."""
    import dataclasses

    from scipy.spatial import cKDTree

    from avplug_msgs_py.sensor_spec import NOISY_SENSOR_GRASP_PARAMS, axial_noise_sigma_m

    exact = SuctionGraspParams()
    noisy = dataclasses.replace(exact, **NOISY_SENSOR_GRASP_PARAMS)
    rng = np.random.default_rng(7)
    cam = np.array([0.0, 0.0, 0.8])

    def seen(points):  # each point displaced along its camera ray by the axial noise at its distance
        ray = points - cam
        dist = np.linalg.norm(ray, axis=1, keepdims=True)
        sigma = axial_noise_sigma_m(dist, noisy.depth_noise_base_m, noisy.depth_noise_quad_m_per_m2,
                                    noisy.depth_noise_z0_m)
        return points + ray / dist * sigma * rng.standard_normal(dist.shape)

    def sealing(points, grasp):
        return gg.observed_elements(points, np.broadcast_to(cam, points.shape), cKDTree(points), 0.01, grasp)

    s = 0.003
    u = np.arange(-0.06, 0.06 + 1e-9, s)
    U, V = np.meshgrid(u, u)
    plate = np.stack([U.ravel(), V.ravel(), np.full(U.size, 0.055)], axis=1)  # z off the 1 cm cell boundaries
    noisy_plate = seen(plate)
    clean = len(sealing(plate, exact))
    assert clean > 100
    assert len(sealing(noisy_plate, exact)) <= clean / 4
    assert len(sealing(noisy_plate, noisy)) >= clean / 3
    a = np.arange(0.0, 0.03 + 1e-9, s)
    A, B = np.meshgrid(a, u[np.abs(u) <= 0.03])
    top = np.stack([A.ravel(), B.ravel(), np.full(A.size, 0.055)], axis=1)
    side = np.stack([np.zeros(A.size), B.ravel(), 0.055 - A.ravel()], axis=1)
    wedge = seen(np.unique(np.round(np.concatenate([top, side]), 6), axis=0))
    el = sealing(wedge, noisy)
    assert len(el) == 0 or np.hypot(el.points[:, 0], el.points[:, 2] - 0.055).min() > 0.5 * noisy.cup_diameter_m / 2
    # no camera known (NaN): nothing is discounted for those points; an exact sensor: nothing at all
    var = gg.point_noise_variance_m2(plate, np.full(plate.shape, np.nan), noisy)
    assert var is not None and np.all(var == 0.0)
    assert gg.point_noise_variance_m2(plate, np.broadcast_to(cam, plate.shape), exact) is None


def test_planner_graspability_noise_model_switch_keeps_the_seen_box_face_graspable(mesh):
    """The planner given the grasp planner's settings for the realistic sensor: the lying box's top face, seen with
    that sensor's axial noise, keeps more of its sealing elements with the noise discounted
    (``graspability_noise_model``, default on); switched off, the planner tests the same points as if the sensor
    were exact, element for element as the planner given no noise model."""
    import dataclasses

    from avplug_msgs_py.sensor_spec import NOISY_SENSOR_GRASP_PARAMS, axial_noise_sigma_m

    noisy = dataclasses.replace(SuctionGraspParams(), **NOISY_SENSOR_GRASP_PARAMS)
    T = lying_box_pose(0.0, 0.0, 0.0)
    camera = TABLETOP.position(50.0, 20.0)
    occ, clean = box_scene(T, camera)
    ray = clean - camera
    dist = np.linalg.norm(ray, axis=1, keepdims=True)
    sigma = axial_noise_sigma_m(dist, noisy.depth_noise_base_m, noisy.depth_noise_quad_m_per_m2,
                                noisy.depth_noise_z0_m)
    pts = clean + ray / dist * sigma * np.random.default_rng(3).standard_normal(dist.shape)

    def observed(points, grasp, **params):
        pl = AvplugPlanner(TABLETOP, mesh, AvplugParams(graspability_gain=True, **params), grasp)
        cur = View.from_arrays(camera)
        pl.reset(cur)
        return pl.plan(occ, points, cur, np.random.default_rng(0)).info['graspability_observed_elements']

    exact_on_clean = observed(clean, SuctionGraspParams())
    as_exact = observed(pts, SuctionGraspParams())
    assert observed(pts, noisy, graspability_noise_model=False) == as_exact
    on = observed(pts, noisy)
    # at 0.55 m the axial noise alone (1.2 mm) turns away a sixth of the face's rings (measured: 243 clean, 203
    # noisy); the discount gives some of them back (208). The sim's frames lose far more (quantization, lateral
    # noise; docs/MEASUREMENTS.md, "The gain's rings and the sensor's noise")
    assert as_exact < on <= exact_on_clean


def test_planner_graspability_model_of_the_box_and_of_the_thin_walled_mug():
    """The model's graspable surface: a box's faces minus a cup radius at the edges; the mug's outer wall although
    its inner surface is only 5 mm away (the far side of a thin wall is not under the ring)."""
    box = gg.graspability_model(box_mesh(), 600)
    x, y, z = BOX_EXTENTS
    r = SuctionGraspParams().cup_diameter_m / 2
    inner = 2 * ((x - 2 * r) * (y - 2 * r) + (x - 2 * r) * (z - 2 * r) + (y - 2 * r) * (z - 2 * r))
    assert 0.85 * inner < box.area_m2.sum() < 1.1 * (2 * (x * y + x * z + y * z))
    assert box.best_view_area_m2 == pytest.approx((x - 2 * r) * (z - 2 * r), rel=0.15)  # the large face
    from sim_bridge import objects

    mug = gg.graspability_model(objects.object_mesh('mug'), 600)
    p, n = mug.points, mug.normals
    outer = (np.abs(n[:, 2]) < 0.3) & ((p[:, :2] * n[:, :2]).sum(axis=1) > 0)
    assert mug.area_m2[outer].sum() > 0.01  # > 100 cm^2 of its ~245 cm^2 outer wall
    assert mug.best_view_area_m2 > 0.0015


def test_planner_graspability_grasp_views_aim_along_the_normals_inside_v(gain_planner):
    planner = gain_planner
    T = lying_box_pose(0.0, 0.0, 10.0)
    camera = TABLETOP.position(50.0, 20.0)
    occ, pts = box_scene(T, camera)
    cur = View.from_arrays(camera)
    planner.reset(cur)
    planner.plan(occ, pts, cur, np.random.default_rng(0))
    elements, _ = planner.surface_elements(occ.support_plane_slice(), np.zeros((0, 3)))
    P, C, anchor = gg.grasp_view_candidates(TABLETOP, elements, 24, 10.0)
    assert len(P) > 24
    assert TABLETOP.contains(P).all() and TABLETOP.on_worksurface(C[:, :2]).all() and np.all(C[:, 2] == 0.0)
    np.testing.assert_allclose(np.linalg.norm(P, axis=1), TABLETOP.radius_m)
    for p, c, j in zip(P, C, anchor):
        v = View.from_arrays(p, c)
        assert axis_angle_deg(v, elements.normals[j]) <= 10.0 + 1e-6
        rel = elements.points[j] - p
        assert np.linalg.norm(rel - (rel @ v.optical_axis) * v.optical_axis) < 1e-9  # the axis hits the anchor


def test_planner_graspability_respects_refused_and_visited_views(mesh):
    T = lying_box_pose(0.0, 0.0, 0.0)
    camera = TABLETOP.position(50.0, 20.0)
    occ, pts = box_scene(T, camera)
    cur = View.from_arrays(camera)
    pl = AvplugPlanner(TABLETOP, mesh, ON)
    pl.reset(cur)
    first = pl.plan(occ, pts, cur, np.random.default_rng(0))
    pl.note_refused(first.best)
    second = pl.plan(occ, pts, cur, np.random.default_rng(0))
    assert second.status == 'ok' and second.info['chosen_graspability'] > 0
    for v in second.views:
        assert not pl._refused.mask(v.p[None], v.c[None])[0]
    # the camera moves to the new best view: from there on, it is visited (not proposed again)
    third = pl.plan(occ, np.zeros((0, 3)), second.best, np.random.default_rng(0))
    assert third.info['case'] == 'partial_remembered' and third.info['chosen_graspability'] > 0
    assert not pl._visited.mask(np.array([v.p for v in third.views]), np.array([v.c for v in third.views])).any()


def _planner_at_a_lying_box(mesh, **params):
    """(box pose, start view, map, target points seen from it, planner with the gain and ``params``, its first plan)
    for the step-6 tests: a box lying at the worksurface centre seen from (theta 50, phi 20)."""
    T = lying_box_pose(0.0, 0.0, 0.0)
    start = View.from_arrays(TABLETOP.position(50.0, 20.0))
    occ, pts = box_scene(T, start.p)
    pl = AvplugPlanner(TABLETOP, mesh, AvplugParams(graspability_gain=True, remember_target_points=False, **params))
    pl.reset(start)
    return T, start, occ, pts, pl, pl.plan(occ, pts, start, np.random.default_rng(0))


@pytest.mark.parametrize('keep', [True, False])
def test_planner_a_view_that_showed_the_target_is_not_offered_again_after_a_recovery(mesh, keep):
    """keep_target_seen_visits: the planner is asked only when no grasp cleared the threshold, so a view whose frame
    showed the target is a fruitless one; it stays visited through the zero-gain recovery (which forgets the other
    visits). Off, the same plan as before the recovery comes back (the loop of issue 11's counter rollouts)."""
    T, start, occ, pts_start, pl, first = _planner_at_a_lying_box(mesh, keep_target_seen_visits=keep)
    params = pl.params
    assert first.status == 'ok'
    fruitless = first.best  # the camera goes there, sees the box, and the grasp planner finds nothing
    _, pts_there = box_scene(T, fruitless.p)
    assert len(pts_there)
    pl.plan(occ, pts_there, fruitless, np.random.default_rng(0))
    # back at the start, seeing nothing of the target in a fully known map: zero gain, the caller resets the map
    assert pl.plan(occ, np.zeros((0, 3)), start, np.random.default_rng(0)).status == 'zero_gain'
    again = pl.plan(occ, pts_start, start, np.random.default_rng(0))
    assert again.status == 'ok'
    near = VisitedViews(params.min_revisit_angle_deg)
    near.add(fruitless)
    offered = near.mask(np.array([v.p for v in again.views]), np.array([v.c for v in again.views]))
    if keep:
        assert not offered.any()
    else:
        assert offered.any() and again.best == first.best


@pytest.mark.parametrize('release', [True, False])
def test_planner_offers_views_that_showed_the_target_again_only_when_a_reset_left_nothing_else(mesh, release):
    """release_target_seen_when_stuck: when every candidate lies near a view kept visited for having shown the target,
    the first answer is zero_gain (the caller resets the map); the plan after that reset offers those views again
    instead of a second zero_gain, which would end the episode with steps left. Off: zero_gain again."""
    _, start, occ, pts, pl, first = _planner_at_a_lying_box(mesh, release_target_seen_when_stuck=release)
    assert first.status == 'ok' and not first.info['target_seen_released']
    # every candidate of this situation has shown the target (as if visited one by one without a grasp)
    for p, c in zip(first.info['candidate_positions'], first.info['candidate_look_at']):
        pl._target_seen.add(View.from_arrays(p, c))
    stuck = pl.plan(occ, pts, start, np.random.default_rng(0))
    assert stuck.status == 'zero_gain' and not stuck.info['target_seen_released']
    after_reset = pl.plan(occ, pts, start, np.random.default_rng(0))
    if release:
        assert after_reset.status == 'ok' and after_reset.info['target_seen_released']
        assert after_reset.best == first.best  # the same situation, the same ranking once nothing is held back
        assert len(pl._target_seen) == 0
    else:
        assert after_reset.status == 'zero_gain' and not after_reset.info['target_seen_released']


def test_planner_graspability_registers_once_while_the_points_fit(mesh):
    T = lying_box_pose(0.02, -0.01, 25.0)
    camera = TABLETOP.position(50.0, 20.0)
    occ, pts = box_scene(T, camera)  # the top and two sides
    cur = View.from_arrays(camera)
    pl = AvplugPlanner(TABLETOP, mesh, ON)
    pl.reset(cur)
    a = pl.plan(occ, pts, cur, np.random.default_rng(0))
    assert a.info['registered'] and a.info['registration_inlier_fraction'] > 0.9
    assert a.info['graspability_model_elements'] > 0  # the two far sides
    # the far sides from another camera: it fits the registered pose, no new registration
    cam2 = TABLETOP.position(45.0, -40.0)
    more = visible_box_points(box_mesh(T_world_object=T), cam2)
    b = pl.plan(occ, more, View.from_arrays(cam2), np.random.default_rng(0))
    assert not b.info['registered']
    # the model's unseen part shrank as the observed part grew
    assert b.info['graspability_observed_elements'] > a.info['graspability_observed_elements']
    assert b.info['graspability_model_elements'] < a.info['graspability_model_elements']
    # a new episode forgets the points and the pose
    pl.reset(cur)
    assert len(pl._fine_points) == 0 and pl._registration is None


def test_planner_graspability_parameters_are_declared_with_ranges():
    from avplug_nodes.core.params import ParamError, field_metadata

    meta = field_metadata(AvplugParams)
    for name in ('graspability_gain', 'graspability_weight', 'graspability_unknown_prior',
                 'graspability_model_weight', 'graspability_reference_cups', 'graspability_elements',
                 'num_grasp_views', 'grasp_view_tilt_deg', 'grasp_view_off_axis_deg', 'max_graspability_rays',
                 'graspability_tool_check', 'tool_check_max_views', 'tool_check_max_pairs'):
        assert meta[name]['description']
    with pytest.raises(ParamError, match='graspability_unknown_prior'):
        AvplugParams(graspability_unknown_prior=1.5)
    with pytest.raises(ParamError, match='grasp_view_off_axis_deg'):
        AvplugParams(grasp_view_off_axis_deg=-5.0)
    with pytest.raises(ParamError, match='tool_check_max_views'):
        AvplugParams(tool_check_max_views=0)
    assert set(SCENARIOS) >= {'bulb_partial', 'bulb_full', 'box_partial'}


def test_off_axis_grasp_views_keep_the_axis_and_put_the_anchor_off_the_image_centre(mesh):
    """``grasp_view_off_axis_deg``: besides the views on each anchor's axis line (the same views, in the same order,
    as without it), cameras placed that far around the line, their axis parallel to it: the anchor's normal within the
    tilt of the axis, the anchor exactly that far off the axis (inside the FOV cone), the look-at on the
    worksurface."""
    T = lying_box_pose(0.0, 0.0, 0.0)
    camera = TABLETOP.position(50.0, 20.0)
    occ, pts = box_scene(T, camera)
    planner = AvplugPlanner(TABLETOP, mesh, ON)
    cur = View.from_arrays(camera)
    planner.reset(cur)
    planner.plan(occ, pts, cur, np.random.default_rng(0))
    elements, _ = planner.surface_elements(occ.support_plane_slice(), np.zeros((0, 3)))
    on_line = gg.grasp_view_candidates(TABLETOP, elements, 24, 10.0)
    P, C, anchor = gg.grasp_view_candidates(TABLETOP, elements, 24, 10.0, 0.0, 18.0)
    assert len(P) > 2 * len(on_line[0])
    assert TABLETOP.contains(P).all() and TABLETOP.on_worksurface(C[:, :2]).all() and np.all(C[:, 2] == 0.0)
    np.testing.assert_allclose(np.linalg.norm(P, axis=1), TABLETOP.radius_m)
    keys = {tuple(np.round(np.concatenate([p, c]), 12)) for p, c in zip(*on_line[:2])}
    off_angles = []
    for p, c, j in zip(P, C, anchor):
        v = View.from_arrays(p, c)
        assert axis_angle_deg(v, elements.normals[j]) <= 10.0 + 1e-6
        rel = elements.points[j] - p
        off = np.degrees(np.arccos(np.clip(rel @ v.optical_axis / np.linalg.norm(rel), -1.0, 1.0)))
        if tuple(np.round(np.concatenate([p, c]), 12)) in keys:
            assert off < 1e-5
        else:
            off_angles.append(off)
    np.testing.assert_allclose(off_angles, 18.0, atol=1e-6)
    assert len(off_angles) == len(P) - len(on_line[0])


# ---------------------------------------------------------------------------- the tool test (graspability_tool_check)
def test_planner_graspability_tool_check_drops_pairs_whose_approach_sweep_meets_an_occupied_voxel(gain_planner):
    """``tool_checked_gain``: a plate 0.14 m above a top-face element, with an opening over it that leaves the line of
    sight free. From straight above the camera's +x is the world's +y, so the camera body (100 x 30 mm, shrunk by
    the map margin and half a voxel to 80 x 10 mm) lies along y: plate voxels 20 mm off the axis along y block the
    approach; along x they clear it, and 40 mm off along y too. The untested G is the same in all three maps."""
    planner = gain_planner
    x = np.array([0.0, 0.0, 0.06])
    el = one_element(x)
    top = view_through(x, [0.0, 0.0, 1.0])
    assert top.p[2] > 0.5
    np.testing.assert_allclose(look_at_pose(top.p, top.c)[:3, 0], [0.0, 1.0, 0.0], atol=1e-9)
    a_ref = planner.reference_area_m2()
    full = 1e-4 / a_ref

    def plate_with_opening(half_x, half_y):
        g = GridBuilder(fill=0, z_top=0.5).plane(1).box((-0.25, 0.25), (-0.25, 0.25), (0.20, 0.20), 1)
        return g.box((-half_x, half_x), (-half_y, half_y), (0.20, 0.20), 0).build()

    cases = {'narrow along y': (plate_with_opening(0.06, 0.01), True),  # centres at y = +-0.02: in the body
             'narrow along x': (plate_with_opening(0.01, 0.06), False),  # centres at x = +-0.02: beside the body
             'wide': (plate_with_opening(0.04, 0.04), False)}  # centres 50 mm off: beside it either way
    for name, (occ, want_blocked) in cases.items():
        res = graspability_of(planner, occ, [top], el)
        assert res.gain[0] == pytest.approx(full), name  # the line of sight is free in every map
        tool = gg.ToolSweeps.build(occ, el, planner.grasp_params, 0.6)
        assert len(tool.blocks.points) > 1000  # the plate and the worksurface
        assert tool.blocked(top.p, top.c, el.points, el.normals).tolist() == [want_blocked], name
        g = gg.tool_checked_gain(res, 0, top.p, top.c, el, tool, a_ref, 64)
        assert g == (0.0 if want_blocked else pytest.approx(full)), name
    # the approach starts at the view: the tool's back end is then 0.23 m behind the camera's front (flange and
    # camera body behind it, the lip ahead of it); a plate there blocks, one beyond it does not
    for plate_z, want_blocked in ((0.72, True), (0.78, False)):
        occ = GridBuilder(fill=0, z_top=0.8).plane(1).box((-0.25, 0.25), (-0.25, 0.25), (plate_z, plate_z), 1).build()
        tool = gg.ToolSweeps.build(occ, el, planner.grasp_params, 0.8)
        assert tool.blocked(top.p, top.c, el.points, el.normals)[0] == want_blocked, plate_z


def test_planner_graspability_tool_check_off_is_the_default_and_on_tests_the_chosen_view(mesh):
    """Off by default (the plans recorded before it are reproduced: ``..._reproduces_the_plans_recorded_...``);
    on, the chosen view is one whose pairs were tool-tested, its G the tested G, and every view ranked below it
    scores no more (G only falls when tested)."""
    assert AvplugParams().graspability_tool_check is False
    T, start, occ, pts, _, _ = _planner_at_a_lying_box(mesh)
    # a wall beside the box's +x long side, as tall as a neighbouring bottle: approaches to that side meet it
    g = GridBuilder(fill=0).plane(1)
    solid_box_voxels(g, T)
    occ = g.box((0.10, 0.11), (-0.15, 0.15), (0.0, 0.25), 1).build()
    pl = AvplugPlanner(TABLETOP, mesh, AvplugParams(graspability_gain=True, graspability_tool_check=True))
    pl.reset(start)
    plan = pl.plan(occ, pts, start, np.random.default_rng(0))
    assert plan.status == 'ok' and plan.info['tool_checked_views'] >= 1
    best = plan.best
    res, elements = pl._gain_state
    i = next(k for k, (p, c) in enumerate(zip(plan.info['candidate_positions'], plan.info['candidate_look_at']))
             if np.allclose(p, best.p) and np.allclose(c, best.c))
    tool = gg.ToolSweeps.build(occ, elements, pl.grasp_params, TABLETOP.radius_m + pl.grasp_params.gripper.length_m)
    want = gg.tool_checked_gain(res, i, best.p, best.c, elements, tool, pl.reference_area_m2(),
                                pl.params.tool_check_max_pairs)
    assert plan.info['chosen_graspability'] == pytest.approx(want) and want > 0.5
    assert np.all(np.diff(plan.scores) <= 1e-12)
