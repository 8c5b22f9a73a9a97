"""Error measures between a simulated displacement and a reference (ground truth).

The main measure, as in the paper's comparisons, is the relative L2 error over all
nodes, ``||u - u_ref|| / ||u_ref||`` with the Frobenius norm of the (n,3) arrays.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from nnwarp.errors import ParameterError


def relative_l2(u: np.ndarray, u_ref: np.ndarray) -> float:
    """Relative L2 error ``||u - u_ref|| / ||u_ref||`` over all nodes.

    Parameters
    ----------
    u : (n,3) displacement to judge.
    u_ref : (n,3) reference displacement.

    Returns
    -------
    float
        The relative error; 0 when both are zero, inf when only ``u_ref`` is zero.

    Raises
    ------
    ParameterError
        When the shapes differ or a value is not finite.
    """
    u = np.asarray(u, dtype=np.float64)
    ref = np.asarray(u_ref, dtype=np.float64)
    if u.shape != ref.shape:
        raise ParameterError(f"relative_l2: shapes differ, {u.shape} vs {ref.shape}")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(ref))):
        raise ParameterError("relative_l2: displacements must be finite")
    diff = float(np.linalg.norm(u - ref))
    norm = float(np.linalg.norm(ref))
    if norm == 0.0:
        return 0.0 if diff == 0.0 else float("inf")
    return diff / norm


def relative_l2_series(us: Sequence[np.ndarray], refs: Sequence[np.ndarray]) -> np.ndarray:
    """Per-frame relative L2 errors of two equally long sequences of (n,3) displacements.

    Parameters
    ----------
    us : T arrays (n,3), or a (T,n,3) array.
    refs : T reference arrays (n,3), or a (T,n,3) array.

    Returns
    -------
    (T,) float64 array of `relative_l2` per frame.
    """
    if len(us) != len(refs):
        raise ParameterError(f"series lengths differ: {len(us)} vs {len(refs)}")
    return np.array([relative_l2(u, r) for u, r in zip(us, refs, strict=True)], dtype=np.float64)


def max_relative_displacement(u: np.ndarray, radius: float) -> float:
    """``max_i |u_i| / r``: the largest nodal displacement on the unit-sphere-scaled model.

    Parameters
    ----------
    u : (n,3) displacement.
    radius : bounding-sphere radius r of the mesh.
    """
    if not radius > 0:
        raise ParameterError(f"radius must be positive, got {radius}")
    return float(np.linalg.norm(np.asarray(u, dtype=np.float64), axis=1).max() / radius)


def summarize(errors: Sequence[float]) -> dict[str, float]:
    """Mean, median and max of a list of errors (NaNs, from failed solves, dropped).

    Returns
    -------
    dict with "count", "mean", "median", "max" (NaN for an empty list).
    """
    e = np.asarray(errors, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"count": 0, "mean": float("nan"), "median": float("nan"), "max": float("nan")}
    return {
        "count": int(e.size),
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "max": float(e.max()),
    }
