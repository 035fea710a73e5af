"""Planar isometries as 2x3 affine matrices ``[A | t]`` acting as ``x -> A @ x + t``."""

from __future__ import annotations

import numpy as np


def rotation(angle_deg: float, center=(0.0, 0.0)) -> np.ndarray:
    """Counter-clockwise rotation by ``angle_deg`` degrees about ``center``; (2,3) float64."""
    a = np.deg2rad(angle_deg)
    A = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    c = np.asarray(center, dtype=np.float64)
    return np.concatenate([A, (c - A @ c)[:, None]], axis=1)


def translation(t) -> np.ndarray:
    """Translation by ``t`` (2,); (2,3) float64."""
    return np.concatenate([np.eye(2), np.asarray(t, dtype=np.float64)[:, None]], axis=1)


def reflection(p0, p1) -> np.ndarray:
    """Reflection in the line through points ``p0`` and ``p1``; (2,3) float64."""
    p0 = np.asarray(p0, dtype=np.float64)
    d = np.asarray(p1, dtype=np.float64) - p0
    d = d / np.linalg.norm(d)
    A = 2.0 * np.outer(d, d) - np.eye(2)
    return np.concatenate([A, (p0 - A @ p0)[:, None]], axis=1)


def glide(p0, p1, shift) -> np.ndarray:
    """Reflection in the line through ``p0``, ``p1`` followed by a translation ``shift``."""
    g = reflection(p0, p1)
    g[:, 2] += np.asarray(shift, dtype=np.float64)
    return g


def compose(g: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The isometry ``g o h`` (apply ``h`` first)."""
    return np.concatenate([g[:, :2] @ h[:, :2], (g[:, :2] @ h[:, 2] + g[:, 2])[:, None]], axis=1)


def inverse(g: np.ndarray) -> np.ndarray:
    """Inverse of an isometry (its linear part is orthogonal)."""
    Ai = g[:, :2].T
    return np.concatenate([Ai, (-Ai @ g[:, 2])[:, None]], axis=1)


def apply(g: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Apply ``g`` (2,3) to points ``X`` (..., 2)."""
    return X @ g[:, :2].T + g[:, 2]


IDENTITY = translation((0.0, 0.0))
