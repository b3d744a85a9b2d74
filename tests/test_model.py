"""Model construction, layouts and validation messages."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_graph.errors import DataShapeError, ModelError
from mocap_graph.filters import gauss_newton_filter
from mocap_graph.model import KinematicModel, Segment
from mocap_graph.priors import compressed_priors

EX1 = np.array([[0, 0, 0, 0, 0], [1, 3, 0, 3, 1], [2, 1, 2, 1, 1], [3, 3, 4, 2, 2]])


def test_example1_layout():
    m = KinematicModel.from_segment_matrix(EX1)
    assert (m.nX, m.nP, m.nW, m.nY, m.nR) == (3, 2, 1, 7, 6)
    assert list(m.state_type) == [1, 1, 2] and list(m.state_spatial) == [2, 1, 2]
    np.testing.assert_array_equal(m.to_segment_matrix(), EX1)


def test_named_description_equals_matrix():
    segs = [Segment("world", None), Segment("body", "world", "hinge", "z"),
            Segment("pos", "body", "slide", "x", sensor="position"),
            Segment("imu", "pos", "hinge", "y", "constant", "quaternion")]
    m = KinematicModel.from_segments(segs)
    np.testing.assert_array_equal(m.to_segment_matrix(), EX1)
    assert m.state_names == ("body.angle", "pos.length.x", "imu.angle")
    assert m.measurement_names[:3] == ("pos.position.x", "pos.position.y", "pos.position.z")
    assert m.residual_names[3:] == ("imu.quaternion.x", "imu.quaternion.y", "imu.quaternion.z")


@pytest.mark.parametrize("seg, needle", [
    (np.zeros((3, 4)), "N x 5"),
    (np.array([[0, 0, 0, 0, 0], [1, 3.5, 0, 3, 1]]), "row 2, column 2: entries must be integers"),
    (np.array([[1, 0, 0, 0, 0], [1, 3, 0, 3, 1]]), "row 1 must be the root"),
    (np.array([[0, 0, 0, 0, 0], [2, 3, 0, 3, 1]]), "row 2: parent 2 must be an earlier row (1..1)"),
    (np.array([[0, 0, 0, 0, 0], [1, 3, 0, 3, 1], [0, 3, 0, 3, 1]]), "row 3: parent 0 must be an earlier row (1..2)"),
    (np.array([[0, 0, 0, 0, 0], [1, 5, 0, 3, 1]]), "row 2: unknown joint type 5"),
    (np.array([[0, 0, 0, 0, 0], [1, 3, 1, 3, 1]]), "row 2: unknown sensor type 1"),
    (np.array([[0, 0, 0, 0, 0], [1, 3, 0, 3, 3]]), "row 2: unknown category 3"),
    (np.array([[0, 0, 0, 0, 0], [1, 3, 0, 0, 1]]), "row 2: a hinge joint needs an axis"),
    (np.array([[0, 0, 0, 0, 0], [1, 1, 0, 0, 1]]), "row 2: a slide joint needs an axis"),
    (np.array([[0, 0, 0, 0, 0], [1, 3, 0, 4, 1]]), "row 2: axis 4 must be 1, 2 or 3"),
    (np.array([[0, 0, 0, 0, 0], [1, 2, 3, 0, 1]]), "row 2: a goniometer (sensor 3) needs a hinge joint"),
    (np.array([[0, 0, 2, 0, 0], [1, 3, 0, 3, 1]]), "row 1 must be the root"),
    (np.array([[0, 0, 0, 0, 0], [1, 3, 0, np.nan, 1]]), "row 2, column 4"),
])
def test_bad_segment_matrix(seg, needle):
    with pytest.raises(ModelError) as exc:
        KinematicModel.from_segment_matrix(seg)
    assert needle in str(exc.value)


def test_bad_named_description():
    with pytest.raises(ModelError, match="parent 'b' must be an earlier segment; it is a later segment"):
        KinematicModel.from_segments([Segment("a", None), Segment("c", "b", "hinge", "x"), Segment("b", "a", "hinge", "x")])
    with pytest.raises(ModelError, match="unknown joint 'ball'"):
        KinematicModel.from_segments([Segment("a", None), Segment("b", "a", "ball")])
    with pytest.raises(ModelError, match="name already used"):
        KinematicModel.from_segments([Segment("a", None), Segment("a", "a", "hinge", "x")])
    with pytest.raises(ModelError, match="root cannot carry a sensor"):
        KinematicModel.from_segments([Segment("a", None, sensor="position")])


def test_data_shape_errors_name_the_field():
    m = KinematicModel.from_segment_matrix(EX1)
    pr = compressed_priors(m, 0.05, [3, 20], [0, 5], 1, 10)
    with pytest.raises(DataShapeError, match=r"6 rows per frame, the model expects 7 \(1 position sensor x 3 \+ 1 quaternion sensor x 4\)"):
        gauss_newton_filter(m, np.zeros((10, 6)), pr)
    Y = np.zeros((10, 7))
    Y[4, 2] = np.inf
    with pytest.raises(DataShapeError, match=r"row 3 \(pos.position.z|seg3.position.z"):
        gauss_newton_filter(m, Y, pr)
    with pytest.raises(DataShapeError, match="S0 must be 3 x 3"):
        from mocap_graph.priors import Priors
        gauss_newton_filter(m, np.zeros((10, 7)), Priors(np.zeros(3), np.eye(2), pr.R, pr.V))
    with pytest.raises(DataShapeError, match="x0 has 4 entries"):
        from mocap_graph.priors import Priors
        gauss_newton_filter(m, np.zeros((10, 7)), Priors(np.zeros(4), pr.S0, pr.R, pr.V))


def test_nan_is_normal_input():
    m = KinematicModel.from_segment_matrix(EX1)
    pr = compressed_priors(m, 0.05, [3, 20], [0, 5], 1, 10, x0=[0, 2, 0.1])
    Y = np.full((5, 7), np.nan)
    est = gauss_newton_filter(m, Y, pr)
    # no data at all: the estimate stays at the prior and its variance grows by R per frame
    np.testing.assert_allclose(est.X, np.tile([0, 2, 0.1], (5, 1)))
    np.testing.assert_allclose(est.Err[:, 1] ** 2, pr.S0[1, 1] + pr.R[1, 1] * np.arange(1, 6))
