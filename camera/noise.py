"""Deterministic hashing and smoothstep interpolation: the building blocks of the value noise.

The ground texture is a function of the seed and the ground position only (not of the order in
which tiles are made), so that tiles generated at different times join seamlessly.
"""

from __future__ import annotations

import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def hash_uniform(seed: int, salt: int, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """Uniform [0, 1) values that depend only on (seed, salt, ia, ib) (splitmix64 finaliser)."""
    with np.errstate(over="ignore"):
        x = (
            ia.astype(np.int64).astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
            + ib.astype(np.int64).astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
            + np.uint64((seed * 0x165667B19E3779F9 + salt * 0x27D4EB2F165667C5) % 2**64)
        )
        x ^= x >> np.uint64(30)
        x *= _M1
        x ^= x >> np.uint64(27)
        x *= _M2
        x ^= x >> np.uint64(31)
    return (x >> np.uint64(11)).astype(np.float64) * (1.0 / 2**53)


def interp_matrix(coords: np.ndarray, spacing: float) -> tuple[np.ndarray, int]:
    """Smoothstep interpolation weights (n, k) from lattice values at multiples of ``spacing``
    to ``coords``; returns the weights and the first lattice index."""
    q = coords / spacing
    k = np.floor(q).astype(np.int64)
    f = q - k
    f = f * f * (3.0 - 2.0 * f)
    k0 = int(k.min())
    m = np.zeros((len(coords), int(k.max()) - k0 + 2))
    rows = np.arange(len(coords))
    m[rows, k - k0] = 1.0 - f
    m[rows, k - k0 + 1] = f
    return m, k0
