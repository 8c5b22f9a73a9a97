"""The paper's Fig. 15 study: one node's displacement over time under a step load.

A constant load is switched on at t = 0 on a body at rest; full nonlinear FEM and
NNWarp (both with the Newmark average-acceleration integrator, undamped by default) are
run at two time steps (1/30 s and 1/150 s) and the displacement of one node (the beam
tip's centre) along the load is recorded. The dominant vibration frequency of each
curve is measured from its mean crossings (`dominant_frequency`), with an FFT peak as a
second estimate.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.evaluate.reference import ReferenceMaterial, build_exact
from nnwarp.fem.loads import DirectionalField
from nnwarp.files import atomic_write_with
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.sim.run import run_simulation, start_state
from nnwarp.sim.state import State
from nnwarp.solvers.newton import NewtonOptions


def fft_peak_frequency(signal: np.ndarray, dt: float, pad: int = 16) -> float:
    """Frequency (Hz) of the largest non-zero FFT peak of a sampled signal.

    The mean is removed, a Hann window applied, the signal zero-padded to ``pad`` times
    its length, and the peak refined by a parabola through the log magnitudes of the
    three bins around it.

    Parameters
    ----------
    signal : (T,) samples.
    dt : sampling interval (s).
    pad : zero-padding factor.
    """
    y = np.asarray(signal, dtype=np.float64)
    if y.ndim != 1 or len(y) < 4:
        raise ParameterError(f"need a 1-D signal of at least 4 samples, got shape {y.shape}")
    y = (y - y.mean()) * np.hanning(len(y))
    n = pad * len(y)
    spec = np.abs(np.fft.rfft(y, n))
    k = int(np.argmax(spec[1:])) + 1
    if 1 <= k < len(spec) - 1:
        a, b, c = np.log(spec[k - 1 : k + 2] + 1e-300)
        denom = a - 2 * b + c
        shift = 0.5 * (a - c) / denom if denom != 0 else 0.0
    else:
        shift = 0.0
    return float((k + shift) / (n * dt))


def crossing_frequency(signal: np.ndarray, dt: float) -> float:
    """Frequency (Hz) from the crossings of the signal's mean (linearly interpolated).

    Two successive crossings are half a period apart, so ``f = (c - 1) / (2 (t_last -
    t_first))`` for c crossings; NaN with fewer than 3 crossings.

    Parameters
    ----------
    signal : (T,) samples.
    dt : sampling interval (s).
    """
    y = np.asarray(signal, dtype=np.float64)
    y = y - y.mean()
    s = np.signbit(y)
    idx = np.flatnonzero(s[1:] != s[:-1])
    if len(idx) < 3:
        return float("nan")
    t = (idx + y[idx] / (y[idx] - y[idx + 1])) * dt
    return float((len(t) - 1) / (2.0 * (t[-1] - t[0])))


def dominant_frequency(signal: np.ndarray, dt: float) -> dict[str, float]:
    """Dominant vibration frequency of a sampled signal.

    Returns
    -------
    {"frequency": mean-crossing estimate (FFT where it has too few crossings),
     "crossing": `crossing_frequency`, "fft": `fft_peak_frequency`} in Hz.
    """
    zc = crossing_frequency(signal, dt)
    ff = fft_peak_frequency(signal, dt)
    return {"frequency": zc if np.isfinite(zc) else ff, "crossing": zc, "fft": ff}


def tip_node(mesh: TetMesh, anchors: np.ndarray) -> int:
    """The node at the centre of the end farthest from the anchors.

    The axis runs from the anchors' centroid to the mesh's centroid; the tip point is the
    centroid of the nodes within 1 % of the radius of the farthest extent along it.
    """
    c = mesh.X[anchors].mean(axis=0)
    axis = mesh.X.mean(axis=0) - c
    axis /= np.linalg.norm(axis)
    proj = (mesh.X - c) @ axis
    far = mesh.X[proj >= proj.max() - 0.01 * mesh.bounding_sphere[1]].mean(axis=0)
    return int(np.argmin(np.linalg.norm(mesh.X - far, axis=1)))


def _run(sim, state: State, forces: np.ndarray, steps: int, node: int, e: np.ndarray) -> np.ndarray:
    """(steps+1,) the displacement of ``node`` along ``e`` from ``state`` on."""
    out = np.zeros(steps + 1)
    out[0] = state.u[node] @ e

    def track(k: int, before: State, new: State, f: np.ndarray) -> None:
        out[k + 1] = new.u[node] @ e

    run_simulation(sim, forces, steps, state=state, after_step=track)
    return out


def trajectory_study(
    mesh: TetMesh,
    anchors: np.ndarray,
    net: MLP,
    magnitude: float,
    direction: tuple[float, float, float] = (0.0, -1.0, 0.0),
    material: object | None = None,
    poisson: float = 0.3,
    dts: tuple[float, ...] = (1 / 30, 1 / 150),
    duration: float = 5.0,
    rayleigh: tuple[float, float] = (0.0, 0.0),
    node: int | None = None,
    png: str | Path | None = None,
) -> dict:
    """Step-load trajectory of one node: NNWarp and linear against full FEM, Newmark.

    Parameters
    ----------
    mesh, anchors, net : body and network.
    magnitude : force per unit volume of the directional step load.
    direction : (3,) load direction.
    material : `nnwarp.evaluate.reference.ReferenceMaterial` (default Neo-Hookean, E 1e4,
        density 1).
    poisson : Poisson's ratio.
    dts : time steps (s).
    duration : simulated seconds.
    rayleigh : (alpha, beta) damping (undamped by default).
    node : tracked node; default `tip_node`.
    png : write the plot here (atomically), if given.

    Returns
    -------
    dict: "node", "node_description", "direction", "magnitude", "runs" (per dt: "dt",
    "time" (T+1,), "full", "nnwarp", "linear" (T+1,) displacements along the load,
    "freq_full", "freq_nnwarp", "freq_linear" (Hz, `dominant_frequency`),
    "frequencies" (all estimates), "curve_error", "seconds"), "png".
    """

    material = material or ReferenceMaterial()
    node = tip_node(mesh, anchors) if node is None else int(node)
    field = DirectionalField(direction, magnitude)
    e = field.load_direction
    runs = []
    for dt in dts:
        steps = int(round(duration / dt))
        setup = material.setup(mesh, anchors, poisson, field, "newmark", dt, rayleigh)
        full = build_exact("full", setup)
        full.newton = NewtonOptions(rtol=1e-5)
        nn = build_exact("nnwarp", setup, net)
        lin = build_exact("linear", setup)
        f = setup.forces()
        seconds = {}
        curves = {}
        t0 = time.perf_counter()
        curves["full"] = _run(full, start_state(full, f), f, steps, node, e)
        seconds["full"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        curves["nnwarp"] = _run(nn, start_state(nn, f), f, steps, node, e)
        seconds["nnwarp"] = time.perf_counter() - t0
        curves["linear"] = _run(lin, start_state(lin, f), f, steps, node, e)
        freqs = {k: dominant_frequency(c, dt) for k, c in curves.items()}
        err = np.linalg.norm(curves["nnwarp"] - curves["full"]) / np.linalg.norm(curves["full"])
        runs.append(
            {
                "dt": dt,
                "time": (np.arange(steps + 1) * dt).tolist(),
                **{k: c.tolist() for k, c in curves.items()},
                "freq_full": freqs["full"]["frequency"],
                "freq_nnwarp": freqs["nnwarp"]["frequency"],
                "freq_linear": freqs["linear"]["frequency"],
                "frequencies": freqs,
                "curve_error": float(err),
                "seconds": seconds,
            }
        )
    result = {
        "node": node,
        "node_description": f"node {node} at {np.round(mesh.X[node], 3).tolist()}",
        "direction": e.tolist(),
        "magnitude": float(magnitude),
        "runs": runs,
        "png": None,
    }
    if png is not None:
        plot_trajectories(result, Path(png))
        result["png"] = str(png)
    return result


def plot_trajectories(result: dict, path: Path) -> None:
    """One panel per time step: full FEM, NNWarp and linear curves of `trajectory_study`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = result["runs"]
    fig, axes = plt.subplots(len(runs), 1, figsize=(8, 3.2 * len(runs)), squeeze=False)
    styles = {
        "full": ("k", "-", "full FEM"),
        "nnwarp": ("C3", "--", "NNWarp"),
        "linear": ("C0", ":", "linear"),
    }
    for ax, run in zip(axes[:, 0], runs, strict=True):
        t = np.asarray(run["time"])
        for key, (color, ls, label) in styles.items():
            hz = run["frequencies"][key]["frequency"]
            ax.plot(t, run[key], color=color, ls=ls, label=f"{label} ({hz:.3f} Hz)")
        ax.set_title(f"Newmark, dt = 1/{round(1 / run['dt'])} s")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("displacement along load")
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{result['node_description']}, step load {result['magnitude']:.3g} per volume")
    fig.tight_layout()
    atomic_write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
