"""Numpy inference of the per-node NNWarp network.

The network maps the 7 per-node features (`nnwarp.nn.features`; docs/method.md) to a
3-vector correction ``w``: ``7 -> 16 -> 16 -> 3`` with tanh hidden layers and a linear output
layer. Inputs and outputs are standardized with the training set's mean and standard
deviation, so the evaluated function is

    z_0 = (x - x_mean) / x_std
    z_k = act(W_k z_{k-1} + b_k)            k = 1 .. L-1   (hidden layers)
    y   = (W_L z_{L-1} + b_L) * y_std + y_mean

This module is the runtime path and depends on numpy only (no torch). Both
standardizations are affine, so they are folded into the first and last layers once,
when the object is built; a call is then ``L`` matrix products and ``L - 1`` in-place
activations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nnwarp.errors import ParameterError

__all__ = ["ACTIVATIONS", "MLP"]

# Rows per block in MLP.__call__: 2048 x 16 float64 activations (256 KiB) fit in L2.
_CHUNK = 2048


def _tanh_inplace(a: np.ndarray) -> np.ndarray:
    return np.tanh(a, out=a)


def _relu_inplace(a: np.ndarray) -> np.ndarray:
    return np.maximum(a, 0.0, out=a)


#: Hidden-layer activations understood by :class:`MLP` (and by the torch trainer).
ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "tanh": _tanh_inplace,
    "relu": _relu_inplace,
}


def _as_float_array(name: str, value: Any, ndim: int) -> np.ndarray:
    """Return ``value`` as a C-contiguous, read-only float64 array of ``ndim`` dimensions."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise ParameterError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    arr = np.array(arr, dtype=np.float64, order="C", copy=True)
    if arr.ndim != ndim:
        raise ParameterError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} holds non-finite values (nan or inf)")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, kw_only=True, eq=False)
class MLP:
    """A fully connected network with standardized inputs and outputs (numpy only).

    Parameters
    ----------
    weights : tuple of (out_k, in_k) float64 arrays
        Layer matrices ``W0, W1, ...``, acting on column vectors (torch's ``Linear``
        convention); ``in_0`` is the number of features and ``in_{k+1} == out_k``.
    biases : tuple of (out_k,) float64 arrays
        Layer offsets ``b0, b1, ...``.
    x_mean, x_std : (n_inputs,) float64 arrays
        Standardization of the inputs; ``x_std > 0``.
    y_mean, y_std : (n_outputs,) float64 arrays
        De-standardization of the outputs (physical units); ``y_std > 0``.
    activation : str
        Hidden-layer activation, a key of :data:`ACTIVATIONS` (``"tanh"``).
    metadata : dict
        JSON-serializable provenance (material, Poisson range, feature coverage, training
        losses, ...); see :mod:`nnwarp.nn.netfile`.

    Raises
    ------
    ParameterError
        If shapes do not chain, a value is not finite, a scale is not positive or the
        activation is unknown. Messages name the array (``W1``, ``b0``, ``x_std``...).

    Notes
    -----
    Arrays are copied to read-only float64 on construction. The class compares by
    identity; compare the arrays to compare two networks.
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    x_mean: np.ndarray
    x_std: np.ndarray
    y_mean: np.ndarray
    y_std: np.ndarray
    activation: str = "tanh"
    metadata: dict[str, Any] = field(default_factory=dict)

    # Folded layers, (in_k, out_k) transposes with the standardizations merged in.
    _wt: tuple[np.ndarray, ...] = field(init=False, repr=False)
    _bf: tuple[np.ndarray, ...] = field(init=False, repr=False)
    _cache: dict[np.dtype, Any] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        weights = tuple(self.weights)
        biases = tuple(self.biases)
        if len(weights) == 0:
            raise ParameterError("an MLP needs at least one layer, got no weights")
        if len(biases) != len(weights):
            raise ParameterError(
                f"got {len(weights)} weight matrices but {len(biases)} bias vectors"
            )
        if self.activation not in ACTIVATIONS:
            raise ParameterError(
                f"activation {self.activation!r} is not one of {sorted(ACTIVATIONS)}"
            )
        if not isinstance(self.metadata, dict):
            raise ParameterError(f"metadata must be a dict, got {type(self.metadata).__name__}")
        ws = tuple(_as_float_array(f"W{k}", w, 2) for k, w in enumerate(weights))
        bs = tuple(_as_float_array(f"b{k}", b, 1) for k, b in enumerate(biases))
        for k, (w, b) in enumerate(zip(ws, bs, strict=True)):
            if b.shape[0] != w.shape[0]:
                raise ParameterError(
                    f"b{k} has shape {b.shape} but W{k} has shape {w.shape}; "
                    f"expected ({w.shape[0]},)"
                )
            if k > 0 and w.shape[1] != ws[k - 1].shape[0]:
                raise ParameterError(
                    f"W{k} has shape {w.shape} but W{k - 1} has {ws[k - 1].shape[0]} "
                    f"outputs; expected ({w.shape[0]}, {ws[k - 1].shape[0]})"
                )
        n_in, n_out = ws[0].shape[1], ws[-1].shape[0]
        norms = {}
        for name, n in (("x_mean", n_in), ("x_std", n_in), ("y_mean", n_out), ("y_std", n_out)):
            arr = _as_float_array(name, getattr(self, name), 1)
            if arr.shape != (n,):
                raise ParameterError(f"{name} has shape {arr.shape}, expected ({n},)")
            if name.endswith("std") and not np.all(arr > 0.0):
                raise ParameterError(f"{name} must be positive, got {arr.tolist()}")
            norms[name] = arr

        object.__setattr__(self, "weights", ws)
        object.__setattr__(self, "biases", bs)
        for name, arr in norms.items():
            object.__setattr__(self, name, arr)

        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # checked below
            # z0 = (x - m)/s  =>  W0 z0 + b0 = (W0/s) x + (b0 - (W0/s) m)
            w_first = ws[0] / norms["x_std"][None, :]
            b_first = bs[0] - w_first @ norms["x_mean"]
            wt = [w_first.T] + [w.T for w in ws[1:]]
            bf = [b_first] + list(bs[1:])
            # y = (W z + b) * s + m  =>  (s W) z + (s b + m)
            wt[-1] = wt[-1] * norms["y_std"][None, :]
            bf[-1] = bf[-1] * norms["y_std"] + norms["y_mean"]
        if not all(np.isfinite(a).all() for a in (*wt, *bf)):  # (x_std = 1e-320 folded to
            # inf: a net that output NaN, loaded)
            raise ParameterError(
                "the standardization folded into the layers overflows (an x_std or y_std"
                " far too small or large, or weights too large): the net's outputs would not"
                " be finite"
            )
        object.__setattr__(self, "_wt", tuple(np.ascontiguousarray(a) for a in wt))
        object.__setattr__(self, "_bf", tuple(np.ascontiguousarray(a) for a in bf))
        object.__setattr__(self, "_cache", {})

    def _folded(self, dtype: np.dtype) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
        """Folded weights and row-tiled biases in ``dtype``, built once per dtype."""
        cached = self._cache.get(dtype)
        if cached is None:
            wts = tuple(w.astype(dtype) for w in self._wt)
            # A bias broadcast over rows of width 16 is slow in numpy; a flat add of a
            # bias tiled over a whole chunk is a plain contiguous loop.
            tiled = tuple(np.tile(b.astype(dtype), _CHUNK) for b in self._bf)
            cached = (wts, tiled)
            self._cache[dtype] = cached
        return cached

    def folded(
        self, dtype: type = np.float64
    ) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
        """The layers with both standardizations folded in, as evaluated by `__call__`.

        Parameters
        ----------
        dtype : precision of the copies (np.float64 or np.float32).

        Returns
        -------
        weights : tuple of (in_k, out_k) arrays, ``z_k = act(z_{k-1} @ weights[k] + biases[k])``
            (no activation after the last), z_0 the raw features.
        biases : tuple of (out_k,) arrays.
        """
        dt = np.dtype(dtype)
        return (
            tuple(w.astype(dt) for w in self._wt),
            tuple(b.astype(dt) for b in self._bf),
        )

    @property
    def n_inputs(self) -> int:
        """Number of input features (7 for NNWarp)."""
        return int(self.weights[0].shape[1])

    @property
    def n_outputs(self) -> int:
        """Number of outputs (3 for NNWarp)."""
        return int(self.weights[-1].shape[0])

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        """Widths from input to output, e.g. ``(7, 16, 16, 3)``."""
        return (self.n_inputs, *(int(w.shape[0]) for w in self.weights))

    @property
    def hidden(self) -> tuple[int, ...]:
        """Widths of the hidden layers, e.g. ``(16, 16)``."""
        return self.layer_sizes[1:-1]

    def zeroed(self) -> MLP:
        """The same net with its output layer and output mean zeroed: it outputs exactly 0
        everywhere (NNWarp with it is the force-rotated linear step), with the same
        metadata (material, coverage)."""
        weights = (*self.weights[:-1], np.zeros_like(self.weights[-1]))
        biases = (*self.biases[:-1], np.zeros_like(self.biases[-1]))
        return MLP(
            weights=weights,
            biases=biases,
            x_mean=self.x_mean,
            x_std=self.x_std,
            y_mean=np.zeros_like(self.y_mean),
            y_std=self.y_std,
            activation=self.activation,
            metadata=dict(self.metadata),
        )

    def __call__(self, features: np.ndarray, *, dtype: type = np.float64) -> np.ndarray:
        """Evaluate the network on a batch of nodes.

        Parameters
        ----------
        features : (N, n_inputs) array_like
            Per-node features in physical (un-standardized) units.
        dtype : {numpy.float64, numpy.float32}
            Arithmetic precision. float64 (default) matches the torch model to about
            1e-12; float32 is about twice as fast, with relative errors near 1e-7.

        Returns
        -------
        (N, n_outputs) numpy array of ``dtype``
            The predicted corrections in physical units.

        Raises
        ------
        ParameterError
            If ``features`` does not have shape ``(N, n_inputs)`` or ``dtype`` is not a
            supported floating type.
        """
        dt = np.dtype(dtype)
        if dt not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ParameterError(f"dtype must be float64 or float32, got {dt}")
        x = np.asarray(features)
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ParameterError(
                f"features must have shape (N, {self.n_inputs}), got {np.shape(features)}"
            )
        x = x.astype(dt, copy=False)
        wts, tiled = self._folded(dt)
        act = ACTIVATIONS[self.activation]
        n = x.shape[0]
        out = np.empty((n, self.n_outputs), dtype=dt)
        # Rows are processed in chunks so the hidden activations stay in cache.
        bufs = [np.empty((min(n, _CHUNK), w.shape[1]), dtype=dt) for w in wts[:-1]]
        last = len(wts) - 1
        for start in range(0, n, _CHUNK):
            stop = min(n, start + _CHUNK)
            rows = stop - start
            h = x[start:stop]
            for k, (wt, tb) in enumerate(zip(wts, tiled, strict=True)):
                dst = out[start:stop] if k == last else bufs[k][:rows]
                np.matmul(h, wt, out=dst)
                flat = dst.reshape(-1)
                np.add(flat, tb[: flat.size], out=flat)
                if k < last:
                    act(flat)
                h = dst
        return out
