"""A realistic sensing model for the simulated wrist camera: a Primesense/Kinect-class structured-light RGB-D sensor.

``SensingParams(mode='ideal' | 'realistic')`` holds every constant (cited in its docstring); ``SensingModel`` applies
them to one ray-cast frame of ``camera.RaycastCamera`` (``RaycastCamera(..., sensing=SensingModel(...))``; the user
switch is ``sim_bridge.scene.SceneConfig.sensing``). Ideal mode is the camera's exact output, untouched.

Realistic depth, per pixel (u, v) of the W x H image, in this order (frames: ROS optical frame, +x image right; the
world frame of ``T_world_camera``; depth = optical-frame z in metres, NaN = no return):

1. Lateral noise (Nguyen, Izadi, Lovell 2012, "Modeling Kinect Sensor Noise for Improved 3D Reconstruction and
   Tracking", 3DIMPVT): the depth at (u, v) is measured from the displaced sample (u + du, v + dv), du, dv ~
   N(0, sigma_L^2) with sigma_L(theta) = 0.8 px + 0.035 px * theta / (pi/2 - theta), theta the angle between the
   pixel's viewing ray and the surface normal. The displaced ray is intersected with the surface of the pixel nearest
   to the sample (its first-hit triangle's plane): exact on planar faces, the tangent plane within half a pixel
   elsewhere; a sample that falls on background or past that plane's horizon gives no return. Edges jitter.
2. Grazing angles: no return where the displaced ray meets the surface at more than ``max_incidence_deg`` from its
   normal (75 deg, see ``SensingParams``).
3. Axial noise (Nguyen et al. 2012): sigma_z(z, theta) = 1.2 mm + 1.9 mm/m^2 * (z - 0.4 m)^2, plus
   0.1 mm * sqrt(m) / sqrt(z) * theta^2 / (pi/2 - theta)^2 for theta > 60 deg. Nguyen et al. measured this spread on
   the sensor's (already disparity-quantized) output, so with quantization on the Gaussian stage draws
   sigma_n = sqrt(max(sigma_z^2 - step^2 / 12, 0)), step = z^2 / (f b q) the local depth step (Sheppard's correction),
   and the output's total spread is sigma_z again (``test_sim_sensing`` checks both stages).
4. Disparity quantization (Khoshelham & Elberink 2012, "Accuracy and Resolution of Kinect Depth Data for Indoor
   Mapping Applications", Sensors 12(2):1437; Konolige & Mihelich 2011, "Technical description of Kinect
   calibration", ROS wiki ``kinect_calibration/technical``): disparity d = f b / z is measured in 1/q px steps
   (q = 8), z -> f b / (round(d q) / q), with f = fx of the intrinsics and the b = 7.5 cm projector-camera baseline.
5. Range limits: no return outside [0.35 m, 1.4 m] (the Carmine 1.09's operating range, FACTS.md).
6. Projector shadow: the projector sits ``projector_side`` * b along the camera's +x axis. A sample whose surface
   point the projector cannot see gets no return: the point is behind its own surface as seen from the projector
   (normal test), or the segment from the point to the projector hits the scene (an open3d ``test_occlusions`` ray
   cast in the camera's own ``RaycastingScene``). Since the baseline is along x, the shadow is a band on the far
   side (-x for a projector at +x) of every depth step, f b (1/z_near - 1/z_far) px wide.

Realistic colour: per scene a directional light (``Lighting``: unit direction toward the light, diffuse and ambient
levels) drawn from its own seeded stream; per pixel albedo * (ambient + diffuse * max(0, n . l)) with the normal
turned toward the camera, plus heteroscedastic sensor noise (variance = read^2 + gain * signal, DN), rounded and
clipped to 0..255 (saturation). Colour, ``target_mask`` and ``body_index`` come from the exact (undisplaced) rays:
the colour camera's view is not degraded by the depth sensor's dropouts, and the ground-truth mask stays exact.

Random numbers: every frame draws one block of 6 x W x H uniform 16-bit integers from the ``numpy.random.Generator``
given to ``render`` (its bit generator's raw 64-bit words, four 16-bit integers each; 3 colour, 2 lateral, 1 axial
per pixel, always all of them, so the stream does not depend on the scene); a 16-bit integer k becomes the standard
normal quantile Phi^-1((k + 1/2) / 65536) (65,536 equiprobable values, tails at +-4.32 sigma, rescaled to unit
variance). On the 2-core development machine numpy's ``standard_normal`` costs ~10 ns a draw, several times this.
Same generator state -> the same frame, bit for bit (on one machine: Embree's and the kernels' float results may
differ in the last bit on another CPU).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Union

import numba
import numpy as np
from scipy.special import ndtri

from avplug_msgs_py.camera_model import CameraIntrinsics
from avplug_msgs_py.sensor_spec import (CARMINE_FAR_M, CARMINE_NEAR_M, GRAZING_DROPOUT_DEG, PRIMESENSE_BASELINE_M,
                                        PRIMESENSE_PROJECTOR_SIDE, NGUYEN_AXIAL_BASE_M, NGUYEN_AXIAL_QUAD_M_PER_M2,
                                        NGUYEN_AXIAL_Z0_M)
from sim_bridge.open3d_import import o3d

SENSING_MODES = ('ideal', 'realistic')
# SceneConfig.seed -> the scene's lighting through its own stream, numpy.random.default_rng([seed, LIGHTING_STREAM]):
# scene placement draws from default_rng(seed) and the world's per-frame noise from default_rng([seed, 7]) (world.py)
LIGHTING_STREAM = 11
DRAWS_PER_PIXEL = 6  # 3 colour channels, 2 lateral displacements, 1 axial deviate
# sigma_L looked up by cos(theta) in 4096 steps: off the formula by < 1e-3 px (its slope in cos(theta) is < 0.9 px
# up to 75 deg), far below the 0.8 px it models
LATERAL_LUT_SIZE = 4096
_QUANTILE_LEVELS = 65536  # one uint16


def _normal_table() -> np.ndarray:
    """(65536,) float32 standard normal quantiles at the midpoints of 65,536 equiprobable bins, unit variance."""
    q = ndtri((np.arange(_QUANTILE_LEVELS, dtype=np.float64) + 0.5) / _QUANTILE_LEVELS)
    return (q / q.std()).astype(np.float32)


NORMAL_TABLE = _normal_table()


@dataclass(frozen=True)
class SensingParams:
    """Constants of the sensing model (``mode='ideal'``: none of them is used; the exact ray-cast frame).

    Depth range (FACTS.md: Fetch's Primesense Carmine 1.09, "best calibrated 0.35-1.4 m", the short-range Carmine's
    specified operating range): ``near_m`` = 0.35 (its near limit), ``far_m`` = 1.4 (its far limit; the sensor
    degrades rather than stops beyond it, but nothing here is calibrated there). The camera's own render limits,
    0.15-3.0 m, still bound colour and mask.

    Structured light: ``baseline_m`` = 0.075 (the ~7.5 cm projector-camera base length of the Kinect / PrimeSense
    design, Khoshelham & Elberink 2012, Sensors 12(2):1437; 0.075 m also in Handa et al.'s simkinect, ICRA 2014);
    ``projector_side`` = +1: the projector is at +x (image right) of the depth camera, so shadows fall on the left of
    foreground edges (the projector and the IR camera sit at the two ends of the PrimeSense bar; which end is +x in
    the optical frame is an assumption about the mounting, -1 mirrors it);
    ``disparity_subpixel`` = 8: disparity in 1/8 px steps (Konolige & Mihelich 2011, ROS wiki
    kinect_calibration/technical; Khoshelham & Elberink 2012; simkinect's round(d * 8) / 8); 0 disables
    quantization (and with it Sheppard's correction of the axial noise, see the module docstring).

    Axial noise (Nguyen, Izadi, Lovell 2012, 3DIMPVT): sigma_z = ``axial_base_m`` (1.2 mm) +
    ``axial_quad_m_per_m2`` (1.9 mm/m^2) * (z - ``axial_z0_m`` (0.4 m))^2, plus ``axial_angle_m_sqrt_m``
    (0.1 mm * sqrt(m)) / sqrt(z) * theta^2 / (pi/2 - theta)^2 for theta > ``axial_angle_onset_deg`` (60 deg).
    Lateral noise (same paper, eq. 3): sigma_L = ``lateral_base_px`` (0.8 px) + ``lateral_angle_px`` (0.035 px) *
    theta / (pi/2 - theta), per image axis.

    Dropouts: ``max_incidence_deg`` = 75: no return beyond it. A modelling choice: Nguyen et al.'s angle terms diverge
    as theta -> 90 deg (at 75 deg the axial term adds ~3 mm at 0.6 m, the lateral one 0.17 px) and structured-light
    returns are lost near grazing incidence; 75 deg is the low end of the 75-80 deg range of the task brief.
    ``shadow_tnear`` = 1e-4: the projector segment (point -> projector, t in [0, 1]) is tested from t = 1e-4 on,
    i.e. 0.035-0.14 mm off the surface at 0.35-1.4 m: >100x the float32 round-off of a hit point within 3 m
    (~2e-7 m), far below any gap between objects that matters to a 1 cm map.

    Lighting (design values, drawn per scene by ``Lighting.draw``): elevation uniform in ``light_elevation_deg`` =
    (35, 90) deg above the worksurface (world z up: ceiling light), azimuth uniform; diffuse level uniform in
    ``light_diffuse`` = (0.45, 0.75); ambient uniform in ``light_ambient`` = (0.20, 0.40). Today's head light is
    ambient 0.35 + diffuse 0.65 (camera.py); these keep the brightest surface at <= 1.15 x albedo (only near-white
    albedos saturate) and the darkest at >= 0.2 x albedo: the red target (220, 25, 25) keeps value >= 44 > the HSV
    detector's ``val_min`` = 20 and its saturation.

    Colour noise (the Poisson-Gaussian sensor model of Foi, Trimeche, Katkovnik, Egiazarian 2008, "Practical
    Poissonian-Gaussian noise modeling and fitting for single-image raw-data", IEEE TIP 17(10)): variance =
    ``rgb_read_noise_dn``^2 + ``rgb_shot_gain_dn`` * signal (0-255 DN): 1.5 DN and 0.02 DN are assumed values for an
    8-bit VGA CMOS colour camera (about 2.5 DN at signal 200), not a Carmine measurement.
    """

    mode: str = 'ideal'
    near_m: float = CARMINE_NEAR_M
    far_m: float = CARMINE_FAR_M
    baseline_m: float = PRIMESENSE_BASELINE_M
    projector_side: int = PRIMESENSE_PROJECTOR_SIDE
    disparity_subpixel: int = 8
    axial_base_m: float = NGUYEN_AXIAL_BASE_M
    axial_quad_m_per_m2: float = NGUYEN_AXIAL_QUAD_M_PER_M2
    axial_z0_m: float = NGUYEN_AXIAL_Z0_M
    axial_angle_m_sqrt_m: float = 0.0001
    axial_angle_onset_deg: float = 60.0
    lateral_base_px: float = 0.8
    lateral_angle_px: float = 0.035
    max_incidence_deg: float = GRAZING_DROPOUT_DEG
    shadow_tnear: float = 1e-4
    light_elevation_deg: tuple[float, float] = (35.0, 90.0)
    light_diffuse: tuple[float, float] = (0.45, 0.75)
    light_ambient: tuple[float, float] = (0.20, 0.40)
    rgb_read_noise_dn: float = 1.5
    rgb_shot_gain_dn: float = 0.02

    def __post_init__(self) -> None:
        if self.mode not in SENSING_MODES:
            raise ValueError(f'sensing mode must be one of {SENSING_MODES}, got {self.mode!r}')
        if not 0.0 < self.near_m < self.far_m:
            raise ValueError(f'need 0 < near_m < far_m, got {self.near_m}, {self.far_m}')
        if not self.baseline_m > 0.0 or self.projector_side not in (-1, 1):
            raise ValueError('baseline_m must be > 0 and projector_side +1 or -1')
        if int(self.disparity_subpixel) != self.disparity_subpixel or self.disparity_subpixel < 0:
            raise ValueError(f'disparity_subpixel must be an integer >= 0, got {self.disparity_subpixel!r}')
        if not 0.0 < self.max_incidence_deg < 90.0 or not 0.0 <= self.axial_angle_onset_deg < 90.0:
            raise ValueError('max_incidence_deg must be in (0, 90) and axial_angle_onset_deg in [0, 90)')
        if min(self.axial_base_m, self.axial_quad_m_per_m2, self.axial_angle_m_sqrt_m, self.lateral_base_px,
               self.lateral_angle_px, self.rgb_read_noise_dn, self.rgb_shot_gain_dn) < 0:
            raise ValueError('noise magnitudes must be >= 0')
        if not 0.0 < self.shadow_tnear < 1.0:
            raise ValueError(f'shadow_tnear must be in (0, 1), got {self.shadow_tnear!r}')
        for name in ('light_elevation_deg', 'light_diffuse', 'light_ambient'):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ValueError(f'{name} must be a range 0 <= lo <= hi, got {(lo, hi)}')
        if self.light_elevation_deg[1] > 90.0:
            raise ValueError('light_elevation_deg must lie within [0, 90]')

    @property
    def realistic(self) -> bool:
        return self.mode == 'realistic'


@dataclass(frozen=True)
class Lighting:
    """A scene's light: ``direction_world`` the unit vector from a surface toward the (distant) light, world frame;
    ``diffuse`` and ``ambient`` levels (dimensionless, multiplying the 0-255 albedo)."""

    direction_world: tuple[float, float, float]
    diffuse: float
    ambient: float

    @staticmethod
    def draw(rng: np.random.Generator, params: SensingParams = SensingParams()) -> 'Lighting':
        """Draw, in this order: azimuth uniform in [0, 2 pi), elevation, diffuse and ambient uniform in their ranges."""
        azimuth = rng.uniform(0.0, 2.0 * np.pi)
        elevation = np.radians(rng.uniform(*params.light_elevation_deg))
        diffuse = rng.uniform(*params.light_diffuse)
        ambient = rng.uniform(*params.light_ambient)
        d = (np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation))
        return Lighting(tuple(float(x) for x in d), float(diffuse), float(ambient))


class SensingModel:
    """Applies ``SensingParams`` (and, realistic, a ``Lighting``) to the camera's ray-cast frame (``apply``)."""

    def __init__(self, params: SensingParams = SensingParams(), lighting: Optional[Lighting] = None):
        if params.realistic and lighting is None:
            raise ValueError('realistic sensing needs a Lighting (Lighting.draw or SensingModel.for_scene)')
        self.params = params
        self.lighting = lighting
        self._segments = np.empty((0, 6), np.float32)  # projector segments, reused between frames
        self._segment_index = np.empty(0, np.int64)
        self._lateral_lut = lateral_sigma_px(np.arccos(np.linspace(0.0, 1.0, LATERAL_LUT_SIZE)), params)

    @classmethod
    def for_scene(cls, sensing: Union[str, SensingParams], seed: int) -> 'SensingModel':
        """The model of a scene: ``sensing`` a mode name (default constants) or ``SensingParams``; realistic lighting
        drawn from ``numpy.random.default_rng([seed, LIGHTING_STREAM])`` (independent of placement and frame noise)."""
        params = SensingParams(mode=sensing) if isinstance(sensing, str) else sensing
        lighting = Lighting.draw(np.random.default_rng([int(seed), LIGHTING_STREAM]), params) \
            if params.realistic else None
        return cls(params, lighting)

    @property
    def realistic(self) -> bool:
        return self.params.realistic

    def apply(self, scene: o3d.t.geometry.RaycastingScene, T_world_camera: np.ndarray, intrinsics: CameraIntrinsics,
              rays: np.ndarray, t_hit: np.ndarray, gid: np.ndarray, normals: np.ndarray, inv_ray_norm: np.ndarray,
              lut: np.ndarray, colors: np.ndarray, is_target: np.ndarray, near_m: float, far_m: float,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One realistic frame from the camera's cast (see the module docstring for the stages).

        scene: the camera's RaycastingScene (for the projector rays); T_world_camera: 4x4 optical-frame pose;
        rays: N x 6 float32 world-frame pixel rays (origin, direction with camera z = 1), N = W x H row-major;
        t_hit / gid / normals: open3d's answer for them (t_hit = depth in metres, normals world frame);
        inv_ray_norm: N float32 1 / |direction|; lut / colors / is_target: the camera's geometry-id -> body table,
        body RGB (0-255, last row = nothing) and target flags; near_m / far_m: the camera's render limits (colour,
        mask). Returns rgb N x 3 uint8, depth_m N float32 (NaN = no return), target_mask N bool (exact) and
        body_index N int32 (-1 = nothing), to be reshaped by the caller.
        """
        p, light = self.params, self.lighting
        if not p.realistic:
            raise ValueError('SensingModel.apply is the realistic path; ideal mode is the camera itself')
        n = t_hit.shape[0]
        if n != intrinsics.width * intrinsics.height:
            raise ValueError(f'{n} rays for a {intrinsics.width} x {intrinsics.height} image')
        # the Generator's raw 64-bit output, four 16-bit uniforms per word (a quarter of rng.integers' time here)
        draws = rng.bit_generator.random_raw(-(-DRAWS_PER_PIXEL * n // 4)).view(np.uint16)
        rgb, mask, index = _shade_lit(t_hit, gid, normals, rays, lut, colors, is_target, np.float32(near_m),
                                      np.float32(far_m), np.asarray(light.direction_world, np.float64),
                                      float(light.ambient), float(light.diffuse), float(p.rgb_read_noise_dn) ** 2,
                                      float(p.rgb_shot_gain_dn), NORMAL_TABLE, draws[:3 * n])
        if self._segments.shape[0] != n:
            self._segments = np.empty((n, 6), np.float32)
            self._segment_index = np.empty(n, np.int64)
        T = np.asarray(T_world_camera, dtype=np.float64)
        origin = np.ascontiguousarray(T[:3, 3])
        projector = origin + p.projector_side * p.baseline_m * T[:3, 0]
        depth, count = _structured_light_depth(
            t_hit, gid, normals, rays, inv_ray_norm, lut, intrinsics.width, intrinsics.height,
            1.0 / float(intrinsics.fx), 1.0 / float(intrinsics.fy), np.ascontiguousarray(T[:3, 0]),
            np.ascontiguousarray(T[:3, 1]), origin, projector, max(float(near_m), p.near_m),
            min(float(far_m), p.far_m), float(intrinsics.fx) * p.baseline_m, float(p.disparity_subpixel),
            p.axial_base_m, p.axial_quad_m_per_m2, p.axial_z0_m, p.axial_angle_m_sqrt_m,
            math.radians(p.axial_angle_onset_deg), self._lateral_lut, math.radians(p.max_incidence_deg),
            NORMAL_TABLE, draws[3 * n:], self._segments, self._segment_index)
        if count:
            occluded = scene.test_occlusions(o3d.core.Tensor.from_numpy(self._segments[:count]),
                                             tnear=p.shadow_tnear, tfar=1.0).numpy()
            depth[self._segment_index[:count][occluded]] = np.nan
        return rgb, depth, mask, index


def axial_sigma_m(z_m: np.ndarray, theta_rad: np.ndarray, params: SensingParams = SensingParams()) -> np.ndarray:
    """Nguyen et al.'s axial standard deviation (metres) at depth z_m (metres) and incidence theta_rad (radians), the
    spread of the sensor's output (quantization included); the same formula as the kernel, vectorized."""
    z = np.asarray(z_m, dtype=np.float64)
    th = np.asarray(theta_rad, dtype=np.float64)
    sigma = params.axial_base_m + params.axial_quad_m_per_m2 * (z - params.axial_z0_m) ** 2
    with np.errstate(divide='ignore', invalid='ignore'):
        extra = params.axial_angle_m_sqrt_m / np.sqrt(z) * th ** 2 / (0.5 * np.pi - th) ** 2
    return sigma + np.where(th > np.radians(params.axial_angle_onset_deg), extra, 0.0)


def lateral_sigma_px(theta_rad: np.ndarray, params: SensingParams = SensingParams()) -> np.ndarray:
    """Nguyen et al.'s lateral standard deviation (pixels, per image axis) at incidence theta_rad (radians), the angle
    capped at ``max_incidence_deg`` (beyond it there is no return anyway)."""
    th = np.minimum(np.asarray(theta_rad, dtype=np.float64), np.radians(params.max_incidence_deg))
    return params.lateral_base_px + params.lateral_angle_px * th / (0.5 * np.pi - th)


def depth_step_m(z_m: np.ndarray, fx_px: float, params: SensingParams = SensingParams()) -> np.ndarray:
    """Depth quantization step (metres) at depth z_m: z^2 / (f b q), the depth change of one 1/q px disparity step."""
    z = np.asarray(z_m, dtype=np.float64)
    return z * z / (fx_px * params.baseline_m * params.disparity_subpixel)


@numba.njit(cache=True, nogil=True, inline='always')
def _acos01(c):
    """arccos of c in [0, 1] (radians) by Abramowitz & Stegun 4.4.45: sqrt(1 - c) times a cubic; |error| < 6.8e-5 rad
    (0.004 deg) over [0, 1], several times cheaper than math.acos."""
    return math.sqrt(1.0 - c) * (1.5707288 + c * (-0.2121144 + c * (0.0742610 - 0.0187293 * c)))


@numba.njit(cache=True, nogil=True)
def _shade_lit(t_hit, gid, normals, rays, lut, colors, is_target, near_m, far_m, light, ambient, diffuse, read_var,
               shot_gain, table, draws):
    """Colour under the scene's directional light plus sensor noise, the exact target mask and body index, in one
    pass over the pixels (draws: 3 uint16 per pixel)."""
    n = t_hit.shape[0]
    rgb = np.empty((n, 3), np.uint8)
    mask = np.zeros(n, np.bool_)
    index = np.full(n, -1, np.int32)
    last = lut.shape[0] - 1
    lx, ly, lz = light[0], light[1], light[2]
    for i in range(n):
        t = t_hit[i]
        g = gid[i]
        k = -1
        if t >= near_m and t <= far_m:
            k = lut[g] if g < last else -1
        s = 0.0
        if k >= 0:
            index[i] = k
            mask[i] = is_target[k]
            nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
            if nx * rays[i, 3] + ny * rays[i, 4] + nz * rays[i, 5] > 0.0:  # turn the normal toward the camera
                nx, ny, nz = -nx, -ny, -nz
            lam = nx * lx + ny * ly + nz * lz
            s = ambient + diffuse * (lam if lam > 0.0 else 0.0)
        for j in range(3):
            v = colors[k, j] * s if k >= 0 else 0.0
            v += math.sqrt(read_var + shot_gain * v) * table[draws[3 * i + j]]
            v = math.floor(v + 0.5)
            rgb[i, j] = np.uint8(0.0 if v < 0.0 else (255.0 if v > 255.0 else v))
    return rgb, mask, index


@numba.njit(cache=True, nogil=True)
def _structured_light_depth(t_hit, gid, normals, rays, inv_ray_norm, lut, width, height, inv_fx, inv_fy, r0, r1,
                            origin, projector, lo_m, hi_m, fb, q, axial_base, axial_quad, axial_z0, axial_angle,
                            onset_rad, lateral_lut, max_inc_rad, table, draws, segments, segment_index):
    """Stages 1-5 of the module docstring and the normal test of stage 6, one pass over the pixels (draws: 3 uint16
    per pixel: du, dv, axial). Writes the projector segment (origin = the sampled surface point, direction = projector
    - point, so t in [0, 1] spans it; world frame) of every surviving pixel into segments / segment_index; returns
    depth (float32, NaN = no return) and their count. q = 0: no quantization."""
    n = t_hit.shape[0]
    depth = np.full(n, np.nan, np.float32)
    last = lut.shape[0] - 1
    half_pi = 0.5 * math.pi
    cos2_max = math.cos(max_inc_rad) ** 2
    cos2_onset = math.cos(onset_rad) ** 2
    fbq = fb * q
    inv_fbq2_12 = 1.0 / (12.0 * fbq * fbq) if q > 0.0 else 0.0
    lateral_top = lateral_lut.shape[0] - 1
    count = 0
    for row in range(height):
        for i in range(row * width, (row + 1) * width):
            # lateral sigma from the pixel's own (undisplaced) incidence; nothing hit: theta = 0
            sigma_l = lateral_lut[lateral_top]
            gi = gid[i]
            if t_hit[i] < math.inf and gi < last and lut[gi] >= 0:
                c = abs(normals[i, 0] * rays[i, 3] + normals[i, 1] * rays[i, 4] + normals[i, 2] * rays[i, 5])
                sigma_l = lateral_lut[int(min(c * inv_ray_norm[i], 1.0) * lateral_top + 0.5)]
            du = sigma_l * table[draws[3 * i]]
            dv = sigma_l * table[draws[3 * i + 1]]
            ju = int(math.floor(i - row * width + du + 0.5))
            jv = int(math.floor(row + dv + 0.5))
            ju = 0 if ju < 0 else (width - 1 if ju >= width else ju)
            jv = 0 if jv < 0 else (height - 1 if jv >= height else jv)
            j = jv * width + ju
            tj = t_hit[j]
            gj = gid[j]
            if not (tj < math.inf) or gj >= last or lut[gj] < 0:
                continue  # the displaced sample sees nothing
            # the displaced ray (camera z = 1) against the plane of pixel j's triangle
            eu = du * inv_fx
            ev = dv * inv_fy
            dx = rays[i, 3] + eu * r0[0] + ev * r1[0]
            dy = rays[i, 4] + eu * r0[1] + ev * r1[1]
            dz = rays[i, 5] + eu * r0[2] + ev * r1[2]
            nx, ny, nz = normals[j, 0], normals[j, 1], normals[j, 2]
            cj = nx * rays[j, 3] + ny * rays[j, 4] + nz * rays[j, 5]
            cp = nx * dx + ny * dy + nz * dz
            if cj * cp <= 0.0:
                continue  # past the plane's horizon
            tp = tj * cj / cp
            if tp <= 0.0:
                continue
            cp2 = cp * cp
            r2 = dx * dx + dy * dy + dz * dz
            if cp2 < cos2_max * r2:
                continue  # grazing incidence
            sigma = axial_base + axial_quad * (tp - axial_z0) * (tp - axial_z0)
            if cp2 < cos2_onset * r2:
                theta = _acos01(min(math.sqrt(cp2 / r2), 1.0))
                sigma += axial_angle / math.sqrt(tp) * theta * theta / ((half_pi - theta) * (half_pi - theta))
            if q > 0.0:  # Sheppard's correction: the quantization below adds step^2 / 12
                var = sigma * sigma - tp * tp * tp * tp * inv_fbq2_12
                sigma = math.sqrt(var) if var > 0.0 else 0.0
            z = tp + sigma * table[draws[3 * i + 2]]
            if q > 0.0:
                if z <= 0.0:
                    continue
                k = math.floor(fbq / z + 0.5)  # disparity in 1/q px steps
                if k <= 0.0:
                    continue
                z = fbq / k
            if not (z >= lo_m and z <= hi_m):
                continue  # out of range
            # projector visibility of the sampled surface point, first the normal test
            px = origin[0] + tp * dx
            py = origin[1] + tp * dy
            pz = origin[2] + tp * dz
            c_cam = nx * (origin[0] - px) + ny * (origin[1] - py) + nz * (origin[2] - pz)
            c_proj = nx * (projector[0] - px) + ny * (projector[1] - py) + nz * (projector[2] - pz)
            if c_cam * c_proj <= 0.0:
                continue  # the projector is behind this surface's plane
            segments[count, 0] = px
            segments[count, 1] = py
            segments[count, 2] = pz
            segments[count, 3] = projector[0] - px
            segments[count, 4] = projector[1] - py
            segments[count, 5] = projector[2] - pz
            segment_index[count] = i
            count += 1
            depth[i] = z
    return depth, count
