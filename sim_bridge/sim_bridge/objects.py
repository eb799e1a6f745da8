"""Watertight meshes of the seed's objects (§4), built procedurally with numpy + trimesh (no mesh files needed).

Every object is a *loft*: a stack of closed cross-sections, each star-shaped around its own centre, joined by
quads and closed by two fan caps. A loft with circular sections is a solid of revolution; non-circular sections give
the spray bottle's rounded-rectangle body and trigger head, the spiral CFL's helical tube and the extinguisher's
valve lever. The construction is watertight by design (every edge is shared by exactly two faces, consistent
winding, positive volume), which the tests check with trimesh.

Object frame (all meshes): metres, z up, the object resting in its canonical stable pose (standing upright) with its
lowest point at z = 0 and its axis on the z axis (x = y = 0). Sizes follow FACTS.md:

* ``a19_bulb`` (the target): A19 bulb, 60 mm widest, 110 mm long, E26 screw base 26 mm, standing on its base.
* ``spiral_bulb``: spiral CFL, 125 mm long, 50 mm wide, a 13 mm helical tube (14 mm pitch) on an E26 base.
* ``flashlight``: 2-D-cell flashlight standing on its tail cap, 250 mm long, barrel 38 mm, head 58 mm.
* ``fire_extinguisher``: the seed's extinguisher, 1.6x higher (400 mm) than the flashlight, its body 1.7x the
  flashlight's 38 mm barrel (65 mm), with a dome, valve and a lever reaching forward (+x).
* ``spray_bottle``: trigger spray bottle, 250 mm tall, 100 x 68 mm body footprint, trigger head on top.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np
import trimesh

# number of vertices per cross-section; 48 keeps a 60 mm bulb's facets under 4 mm while a scene stays < 50k triangles
DEFAULT_SEGMENTS = 48


@dataclass(frozen=True)
class ObjectSpec:
    """A built-in object type: its mesh factory, RGB colour (0-255) and mass (kg)."""

    name: str
    factory: Callable[[], trimesh.Trimesh]
    color_rgb: tuple[int, int, int]
    mass_kg: float


def loft(z_m: np.ndarray, radius_fn: Callable[[np.ndarray, float], np.ndarray],
         centre_fn: Callable[[float], tuple[float, float]] | None = None,
         segments: int = DEFAULT_SEGMENTS) -> trimesh.Trimesh:
    """A watertight solid from cross-sections stacked along z.

    z_m: increasing section heights (metres, >= 2 values). radius_fn(angles_rad, z) -> radii (metres, > 0) of the
    section at height z, sampled at ``segments`` angles; centre_fn(z) -> (x, y) centre of that section (default the
    z axis). Faces wind counter-clockwise seen from outside (outward normals).
    """
    z = np.asarray(z_m, dtype=np.float64)
    if z.ndim != 1 or z.size < 2 or np.any(np.diff(z) <= 0):
        raise ValueError('loft needs >= 2 strictly increasing section heights')
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    n_sec = z.size
    verts = np.empty((n_sec * segments + 2, 3))
    centres = np.zeros((n_sec, 2))
    for i, zi in enumerate(z):
        r = np.asarray(radius_fn(angles, float(zi)), dtype=np.float64)
        if np.any(r <= 0):
            raise ValueError(f'loft section at z = {zi:.4f} m has a non-positive radius')
        cx, cy = centre_fn(float(zi)) if centre_fn is not None else (0.0, 0.0)
        centres[i] = (cx, cy)
        s = slice(i * segments, (i + 1) * segments)
        verts[s, 0] = cx + r * np.cos(angles)
        verts[s, 1] = cy + r * np.sin(angles)
        verts[s, 2] = zi
    bottom, top = n_sec * segments, n_sec * segments + 1
    verts[bottom] = (*centres[0], z[0])
    verts[top] = (*centres[-1], z[-1])

    k = np.arange(segments)
    k1 = (k + 1) % segments
    rows = np.arange(n_sec - 1)[:, None] * segments
    a, b = rows + k, rows + k1  # ring i
    c, d = a + segments, b + segments  # ring i + 1
    side = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    cap_bottom = np.stack([np.full(segments, bottom), k1, k], -1)
    last = (n_sec - 1) * segments
    cap_top = np.stack([np.full(segments, top), last + k, last + k1], -1)
    faces = np.concatenate([side, cap_bottom, cap_top]).astype(np.int64)
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=False)
    return mesh


def revolve_profile(profile_zr_m: np.ndarray, segments: int = DEFAULT_SEGMENTS) -> trimesh.Trimesh:
    """Solid of revolution about z of a (z, r) profile (metres), z increasing, r > 0 (linear between samples)."""
    prof = np.asarray(profile_zr_m, dtype=np.float64)
    z, r = prof[:, 0], prof[:, 1]
    return loft(z, lambda ang, zi: np.full_like(ang, np.interp(zi, z, r)), segments=segments)


def _superellipse_radius(angles: np.ndarray, a_m: float, b_m: float, exponent: float = 4.0) -> np.ndarray:
    """Polar radius of a superellipse |x/a|^n + |y/b|^n = 1 (a rounded rectangle for n ~ 4)."""
    c = np.abs(np.cos(angles)) / a_m
    s = np.abs(np.sin(angles)) / b_m
    return (c ** exponent + s ** exponent) ** (-1.0 / exponent)


def _smooth(z: np.ndarray, z0: float, z1: float) -> np.ndarray:
    """Smoothstep from 0 at z0 to 1 at z1."""
    t = np.clip((np.asarray(z) - z0) / (z1 - z0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _sphere_cap(z_centre: float, radius: float, z_from: float, n: int = 14) -> np.ndarray:
    """(z, r) samples of a sphere of ``radius`` centred on the axis at ``z_centre``, from z_from to (almost) the pole."""
    z_top = z_centre + radius - 2e-4  # a tiny flat top: the fan cap closes it
    z = z_from + (z_top - z_from) * np.sin(np.linspace(0.0, np.pi / 2, n)) ** 0.7
    r = np.sqrt(np.maximum(radius ** 2 - (z - z_centre) ** 2, 1e-6 ** 2))
    return np.stack([z, np.maximum(r, 1.5e-3)], -1)


def _e26_screw(z0: float, z1: float, r_m: float = 0.013, pitch_m: float = 3.6e-3, depth_m: float = 6e-4,
               n: int = 18) -> np.ndarray:
    """(z, r) samples of an E26 screw shell: radius r_m with a thread ripple (axisymmetric rings)."""
    z = np.linspace(z0, z1, n)
    return np.stack([z, r_m - depth_m * 0.5 * (1.0 - np.cos(2.0 * np.pi * (z - z0) / pitch_m))], -1)


def make_a19_bulb() -> trimesh.Trimesh:
    """The target: A19 bulb, 110 mm long, 60 mm widest, standing on its E26 base (object frame, metres)."""
    base = [(0.0, 0.0110), (0.004, 0.0125)]
    screw = _e26_screw(0.005, 0.026).tolist()
    neck = [(0.028, 0.0140), (0.034, 0.0165), (0.042, 0.0185), (0.050, 0.0215), (0.058, 0.0260), (0.066, 0.0290)]
    glass = _sphere_cap(0.080, 0.030, 0.071).tolist()
    return revolve_profile(np.array(base + screw + neck + glass))


def make_spiral_bulb() -> trimesh.Trimesh:
    """Spiral CFL: E26 base, 50 mm housing, a helical tube (13 mm, 14 mm pitch) up to 125 mm (metres)."""
    z_base = np.array([0.0, 0.004])
    z_screw = np.linspace(0.005, 0.026, 8)
    z_house = np.linspace(0.028, 0.048, 6)
    z_spiral = np.linspace(0.050, 0.119, 70)
    z_tip = np.array([0.1215, 0.124, 0.125])
    z = np.concatenate([z_base, z_screw, z_house, z_spiral, z_tip])
    pitch_m, core_m, helix_r_m, tube_r_m = 0.014, 0.012, 0.0185, 0.0065

    def radius(ang: np.ndarray, zi: float) -> np.ndarray:
        if zi < 0.005:
            return np.full_like(ang, 0.0110 + 0.0015 * zi / 0.004)
        if zi < 0.027:
            return np.full_like(ang, 0.0130)
        if zi < 0.049:
            return np.full_like(ang, 0.0170 + 0.0080 * _smooth(zi, 0.028, 0.040))
        if zi <= 0.1195:
            # a horizontal cut through a helical tube: at angle ang the nearest tube centre is delta above/below
            delta = np.mod(zi - 0.056 - pitch_m * ang / (2.0 * np.pi) + 0.5 * pitch_m, pitch_m) - 0.5 * pitch_m
            tube = helix_r_m + np.sqrt(np.maximum(tube_r_m ** 2 - delta ** 2, 0.0))
            return np.maximum(core_m, tube)
        # rounded top of the spiral
        t = (zi - 0.1195) / (0.125 - 0.1195)
        return np.full_like(ang, (helix_r_m + 0.002) * np.sqrt(max(1.0 - t * t, 0.04)))

    return loft(z, radius)


def make_flashlight() -> trimesh.Trimesh:
    """2-D-cell flashlight standing on its tail: 250 mm, barrel 38 mm, head 58 mm, lens at the top (metres)."""
    profile = [(0.0, 0.0170), (0.003, 0.0190), (0.180, 0.0190), (0.186, 0.0200), (0.200, 0.0250), (0.212, 0.0285),
               (0.218, 0.0290), (0.246, 0.0290), (0.2485, 0.0280), (0.250, 0.0265)]
    barrel = revolve_profile(np.array(profile))
    return barrel


def make_fire_extinguisher() -> trimesh.Trimesh:
    """Small extinguisher, 1.6x the flashlight's height (400 mm) and 1.7x its width: body, dome, valve, lever."""
    z = np.concatenate([np.array([0.0, 0.004]), np.linspace(0.01, 0.30, 6), np.linspace(0.31, 0.345, 8),
                        np.array([0.350, 0.360, 0.366, 0.372, 0.380, 0.388, 0.394, 0.400])])
    body_r = 0.0323 * 1.0  # 1.7 x the 38 mm barrel = 65 mm

    def radius(ang: np.ndarray, zi: float) -> np.ndarray:
        if zi <= 0.004:
            return np.full_like(ang, body_r - 0.003 + 0.003 * zi / 0.004)
        if zi <= 0.30:
            return np.full_like(ang, body_r)
        if zi <= 0.345:  # dome
            t = (zi - 0.30) / 0.045
            return np.full_like(ang, max(body_r * np.sqrt(max(1.0 - t * t, 0.0)), 0.011))
        if zi <= 0.366:  # valve neck
            return np.full_like(ang, 0.011)
        # valve head with the carrying handle / lever: an elongated section reaching forward (+x)
        return _superellipse_radius(ang, 0.049 if zi < 0.394 else 0.042, 0.012, 4.0)

    def centre(zi: float) -> tuple[float, float]:
        return (0.022 * _smooth(zi, 0.366, 0.372), 0.0) if zi > 0.366 else (0.0, 0.0)

    return loft(z, radius, centre)


def make_spray_bottle() -> trimesh.Trimesh:
    """Trigger spray bottle, 250 mm tall: 100 x 68 mm rounded body, shoulder, neck, trigger head with nozzle (+x)."""
    z = np.concatenate([np.array([0.0, 0.004]), np.linspace(0.01, 0.15, 4), np.linspace(0.155, 0.19, 8),
                        np.array([0.195, 0.200, 0.205, 0.212, 0.22, 0.235, 0.245, 0.25])])

    def radius(ang: np.ndarray, zi: float) -> np.ndarray:
        body = _superellipse_radius(ang, 0.050, 0.034, 4.0)
        if zi <= 0.004:
            return body - 0.003 * (1.0 - zi / 0.004)
        if zi <= 0.15:
            return body
        if zi <= 0.19:  # shoulder: the rounded rectangle blends into the 30 mm neck
            t = _smooth(zi, 0.15, 0.19)
            return (1.0 - t) * body + t * 0.015
        if zi <= 0.205:
            return np.full_like(ang, 0.015)
        # trigger head: long forward (+x), narrow sideways
        return _superellipse_radius(ang, 0.045 if zi < 0.245 else 0.040, 0.019, 4.0)

    def centre(zi: float) -> tuple[float, float]:
        if zi <= 0.15:
            return (0.0, 0.0)
        if zi <= 0.205:  # the neck sits towards the back of the body, under the head's rear
            return (-0.012 * _smooth(zi, 0.15, 0.19), 0.0)
        return (-0.012 + 0.030 * _smooth(zi, 0.205, 0.212), 0.0)

    return loft(z, radius, centre)


OBJECT_SPECS: dict[str, ObjectSpec] = {
    'a19_bulb': ObjectSpec('a19_bulb', make_a19_bulb, (220, 25, 25), 0.03),
    'spiral_bulb': ObjectSpec('spiral_bulb', make_spiral_bulb, (238, 238, 228), 0.06),
    'flashlight': ObjectSpec('flashlight', make_flashlight, (35, 60, 150), 0.35),
    'fire_extinguisher': ObjectSpec('fire_extinguisher', make_fire_extinguisher, (175, 178, 186), 1.2),
    'spray_bottle': ObjectSpec('spray_bottle', make_spray_bottle, (120, 200, 225), 0.5),
}
TARGET_OBJECT = 'a19_bulb'


@lru_cache(maxsize=None)
def _cached_mesh(name: str) -> trimesh.Trimesh:
    return OBJECT_SPECS[name].factory()


def object_mesh(name: str) -> trimesh.Trimesh:
    """A fresh copy of the built-in object's mesh (object frame, metres). KeyError names the unknown object."""
    if name not in OBJECT_SPECS:
        raise KeyError(f'unknown object {name!r}; built-in objects: {sorted(OBJECT_SPECS)}')
    return _cached_mesh(name).copy()


def target_mesh() -> trimesh.Trimesh:
    """The target A19 bulb (object frame, z up, as it rests in its canonical pose)."""
    return object_mesh(TARGET_OBJECT)
