"""Elementwise operations shared by the scalar and the batched core.

Every equation of the core is written once, on components (``q1, q2, ...``), against one of these
namespaces. With :data:`SCALAR` the components are Python floats (a single run, fastest for 2x2
matrices); with :data:`ARRAY` they are numpy arrays of shape ``(B,)`` (a batch of ``B`` runs).
"""
from __future__ import annotations

import math

import numpy as np


class _Scalar:
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    sqrt = staticmethod(math.sqrt)
    exp = staticmethod(math.exp)
    maximum = staticmethod(max)
    minimum = staticmethod(min)
    fabs = staticmethod(abs)

    @staticmethod
    def sign(x):
        return (x > 0) - (x < 0)

    @staticmethod
    def where(cond, a, b):
        return a if cond else b


class _Array:
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    sqrt = staticmethod(np.sqrt)
    exp = staticmethod(np.exp)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    fabs = staticmethod(np.abs)
    sign = staticmethod(np.sign)
    where = staticmethod(np.where)


SCALAR = _Scalar()
ARRAY = _Array()


def broadcast(x, B: int) -> np.ndarray:
    """``x`` (a float or a (B,) array) as a fresh, writable (B,) float array: a batch's per-run value."""
    return np.broadcast_to(np.asarray(x, dtype=float), (B,)).copy()
