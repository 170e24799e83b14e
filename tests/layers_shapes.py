"""Synthetic volumetric wounds with analytic truth for the layer tests (mm)."""

from __future__ import annotations

import math

import numpy as np

from jaxplan.cloud import PointCloud


def _jittered_grid(rng, half, density):
    """``(x, y)``: a square grid over ``[-half, half]²`` at ``density`` points/mm², each point jittered in its cell."""
    h = 1.0 / np.sqrt(density)
    g = np.arange(-half, half, h) + h / 2
    X, Y = np.meshgrid(g, g)
    x = X.ravel() + rng.uniform(-0.5, 0.5, X.size) * h
    y = Y.ravel() + rng.uniform(-0.5, 0.5, X.size) * h
    return x, y


def _plane(rng, half, density, hole_r):
    x, y = _jittered_grid(rng, half, density)
    keep = np.hypot(x, y) > hole_r
    return np.c_[x[keep], y[keep], np.zeros(keep.sum())]


def cylinder_hole(radius=6.0, depth=3.0, half=20.0, density=6.0, noise=0.0, seed=0) -> PointCloud:
    """A plane z = 0 with a flat-bottomed cylindrical hole (``label`` 1: bottom and wall)."""
    rng = np.random.default_rng(seed)
    plane = _plane(rng, half, density, radius)
    x, y = _jittered_grid(rng, radius, density)
    inb = np.hypot(x, y) < radius
    bottom = np.c_[x[inb], y[inb], np.full(inb.sum(), -depth)]
    n_wall = int(round(2 * np.pi * radius * depth * density))
    th = rng.uniform(0, 2 * np.pi, n_wall)
    zw = rng.uniform(-depth, 0.0, n_wall)
    wall = np.c_[radius * np.cos(th), radius * np.sin(th), zw]
    nw = np.c_[-np.cos(th), -np.sin(th), np.zeros(n_wall)]
    P = np.r_[plane, bottom, wall]
    N = np.r_[np.tile([0, 0, 1.0], (len(plane) + len(bottom), 1)), nw]
    lab = np.r_[np.zeros(len(plane), int), np.ones(len(bottom) + n_wall, int)]
    if noise:
        P = P + N * rng.normal(0, noise, (len(P), 1))
    return PointCloud(P, normals=N, fields={"label": lab})


def bowl(radius=5.0, half=16.0, density=6.0, seed=0) -> PointCloud:
    """A plane z = 0 with a hemispherical bowl of ``radius`` centred at the origin (``label`` 1)."""
    rng = np.random.default_rng(seed)
    plane = _plane(rng, half, density, radius)
    n = int(round(2 * np.pi * radius**2 * density))
    z = -rng.uniform(0.0, 1.0, n)  # area-uniform on the lower hemisphere (Archimedes)
    th = rng.uniform(0, 2 * np.pi, n)
    r = np.sqrt(1 - z**2)
    u = np.c_[r * np.cos(th), r * np.sin(th), z]
    P = np.r_[plane, radius * u]
    N = np.r_[np.tile([0, 0, 1.0], (len(plane), 1)), -u]
    lab = np.r_[np.zeros(len(plane), int), np.ones(n, int)]
    return PointCloud(P, normals=N, fields={"label": lab})


def curved_skin(x, y):
    """The curved, asymmetric skin of :func:`curved_hole` (mm): curved enough to pin a rigid registration."""
    return 0.012 * x**2 + 0.006 * y**2 + 0.0008 * x * y**2


def curved_hole(radius=4.0, depth=2.0, half=14.0, density=4.0, noise=0.0, seed=0) -> PointCloud:
    """A curved skin (:func:`curved_skin`) with a flat-walled hole of ``depth`` below it (``label`` 1: bottom and
    wall), the hole's bottom following the skin."""
    rng = np.random.default_rng(seed)
    plane = _plane(rng, half, density, radius)
    plane[:, 2] = curved_skin(plane[:, 0], plane[:, 1])
    x, y = _jittered_grid(rng, radius, density)
    inb = np.hypot(x, y) < radius
    bottom = np.c_[x[inb], y[inb], curved_skin(x[inb], y[inb]) - depth]
    n_wall = int(round(2 * np.pi * radius * depth * density))
    th = rng.uniform(0, 2 * np.pi, n_wall)
    xw, yw = radius * np.cos(th), radius * np.sin(th)
    wall = np.c_[xw, yw, curved_skin(xw, yw) - rng.uniform(0.0, depth, n_wall)]
    P = np.r_[plane, bottom, wall]
    lab = np.r_[np.zeros(len(plane), int), np.ones(len(bottom) + n_wall, int)]
    if noise:
        P = P + np.c_[np.zeros((len(P), 2)), rng.normal(0, noise, len(P))]
    return PointCloud(P, fields={"label": lab})


def rigid(deg, axis, t):
    """The 4x4 rigid transform: a rotation of ``deg`` degrees about ``axis`` (Rodrigues), then the translation
    ``t`` (mm)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = math.radians(deg)
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
    T[:3, 3] = t
    return T
