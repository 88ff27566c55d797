"""The compiled lowest-skin-point kernel: the numpy formula's answer bit for bit."""

import numpy as np
import pytest

from workers.foot import FootModel
from workers.foot.geometry import lowest_skin


def test_lowest_skin_equals_numpy_bit_for_bit_and_a_brute_force_rotation():
    model = FootModel.from_level("coarse")
    rng = np.random.default_rng(1)
    theta = np.concatenate([rng.uniform(-1.0, 0.6, 2000), [0.0, -0.0, np.pi / 2]])
    for skin in (model._skin, model._ball_heel):
        s, c = np.sin(theta)[:, None], np.cos(theta)[:, None]
        numpy_way = np.min(s * skin[:, 0] + c * skin[:, 1], axis=1)
        np.testing.assert_array_equal(lowest_skin(skin, theta), numpy_way)
        # independent: rotate the nodes by a rotation matrix and take the lowest y
        for t in theta[:20]:
            rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
            assert abs(lowest_skin(skin, np.array([t]))[0] - (skin @ rot.T)[:, 1].min()) < 1e-15
    # in_contact is the sign of the indentation that uses it
    poses = np.column_stack([rng.uniform(0.03, 0.12, 500), rng.uniform(-0.9, 0.5, 500)])
    np.testing.assert_array_equal(model.in_contact(poses), model.indentation(poses) > 0)


def test_the_shape_is_the_models_geometry_and_identity_without_its_solver():
    """FootShape (what the coordinator and the surrogate build) answers the contact test, the
    envelope and the pose check exactly as the FE model does, and has the same fingerprint."""
    from workers.foot import FootShape, PoseOutsideEnvelope

    model, shape = FootModel.from_level("coarse"), FootShape.from_level("coarse")
    assert shape.fingerprint == model.fingerprint
    assert not hasattr(shape, "solver") and not hasattr(shape, "contact")
    rng = np.random.default_rng(2)
    poses = np.column_stack([rng.uniform(0.03, 0.12, 300), rng.uniform(-0.9, 0.4, 300)])
    np.testing.assert_array_equal(shape.indentation(poses), model.indentation(poses))
    np.testing.assert_array_equal(shape.in_contact(poses), model.in_contact(poses))
    theta = np.linspace(-0.9, 0.4, 50)
    np.testing.assert_array_equal(
        shape.lowest_talus_height(theta), model.lowest_talus_height(theta)
    )
    assert shape.envelope == model.envelope
    deep = float(shape.lowest_talus_height(np.array([0.0]))[0]) - 1e-3
    for foot in (shape, model):
        with pytest.raises(PoseOutsideEnvelope, match="indents the undeformed"):
            foot.check_pose(deep, 0.0)


def test_the_shells_build_the_shape_not_the_solver():
    """The coordinator's and the surrogate's shells need the contact test, the envelope and the
    fingerprint only: they build FootShape (the report, which solves poses for its fields, and
    the workers build the FE model)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    for name in ("coordinator/farm.py", "coordinator/service.py", "coordinator/embedded.py",
                 "surrogate/service.py", "surrogate/cli.py", "surrogate/client.py"):  # fmt: skip
        text = (root / name).read_text()
        assert "FootModel" not in text and "FootShape" in text, name
