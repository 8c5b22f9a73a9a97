"""The physics check, refinement and their reports (found by a defect hunt): a refine
fallback that would drop a prescribed motion or has no refiner, a comparison's static
refinement figure, a residual at round-off read as a load too small, the [[bodies]]
check's contact nodes."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.scene import Scene, run_scene

BEAM = {"generator": "beam", "resolution": [8, 2, 2], "anchors": "x > 2.999"}


def test_a_refine_fallback_that_cannot_hold_the_scene_is_refused(tmp_path) -> None:
    """With a turned end face the refined frames zeroed it (|u| 0, not 1) and the check
    read 3.5e-8; on a device the fallback was an AttributeError traceback."""
    twist = {
        "mesh": BEAM,
        "material": {"young": 2e3},
        "method": {"name": "nnwarp", "max_residual": 1e-3, "on_residual": "refine"},
        "constraints": [
            {
                "where": "x < -2.999",
                "components": "xyz",
                "rotation": {"axis": [1.0, 0.0, 0.0], "degrees": 90.0, "center": [-3, 0, 0]},
                "ramp": 0.1,
            }
        ],
        "output": {"folder": str(tmp_path / "t"), "frames": 2},
    }
    with pytest.raises(ParameterError, match="does not hold prescribed displacements"):
        run_scene(Scene.from_dict(twist), progress=False)
    plain = {**twist, "constraints": [], "output": {"folder": str(tmp_path / "p"), "frames": 2}}
    pytest.importorskip("torch")
    with pytest.raises(ParameterError, match="has no refinement: use warn or stop"):
        run_scene(Scene.from_dict(plain), progress=False, device="torch-cpu")


def test_a_static_comparison_reports_its_poses_refinement() -> None:
    """The row's figure was the last timing frame's refinement (1 iteration to 5e-7)
    beside a static pose at 0.315."""
    from nnwarp.evaluate.compare import CompareConfig, run_comparison
    from nnwarp.mesh.generate import box_beam

    mesh = box_beam((6.0, 1.0, 1.0), (12, 2, 2))
    anchors = np.flatnonzero(mesh.X[:, 0] > 2.9)
    config = CompareConfig(static=True, refine=10, timing_frames=2, young=2000.0)
    row = run_comparison(mesh, anchors, ["nnwarp"], config)["methods"]["nnwarp"]
    residuals = row["refine"]["residuals"]
    assert len(residuals) == 11 and residuals[-1] == pytest.approx(row["residual"], rel=1e-9)


def test_an_exact_pose_is_said_to_be_in_equilibrium_not_a_load_too_small() -> None:
    from nnwarp.sim.residual import BLIND, unresolved_reading

    assert "in equilibrium to the round-off" in unresolved_reading(2.9e-12)
    assert "the load is too small" in unresolved_reading(2.9e5, "poses")
    assert "too small" in unresolved_reading(BLIND)


def test_a_bodies_scene_leaves_its_contact_nodes_out_of_the_check(tmp_path) -> None:
    """The same body on a plane read 20-36 alone and 30-53 as one of [[bodies]] (under the
    node projection, before the contact went through the step's compliance)."""
    common = {
        "material": {"young": 2000.0},
        "method": {"name": "full"},
        "integrator": {"dt": 0.02},
        "colliders": [{"type": "plane", "point": [0.0, -0.55, 0.0], "normal": [0.0, 1.0, 0.0]}],
    }
    mesh = {"generator": "beam", "resolution": [8, 2, 2]}
    alone = {**common, "mesh": {**mesh, "anchors": "x > 2.9"}}
    bodies = {**common, "mesh": mesh, "bodies": [{"name": "only", "mesh": {"anchors": "x > 2.9"}}]}
    runs = []
    for k, scene in enumerate((alone, bodies)):
        scene["output"] = {"folder": str(tmp_path / str(k)), "frames": 10}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            runs.append(run_scene(Scene.from_dict(scene), progress=False).residuals)
    # the body touches the plane (before contact the residual is round-off); through the
    # step's compliance the rest of the body answers the contact: 0.04, where the node
    # projection left the interior loaded (20-36)
    assert max(runs[0]) > 1e-2
    np.testing.assert_allclose(runs[1], runs[0], rtol=1e-6, atol=1e-12)
