"""The compiled lowest-skin-point kernel: the numpy formula's answer bit for bit."""

import numpy as np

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
