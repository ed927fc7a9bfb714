import numpy as np
import pytest

from traceforge.geometry import matrix_to_quat, quat_to_matrix
from traceforge.synthetic.writers import MSGDEFS, depth_to_u16, write_video


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    q[:4] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # each branch of the solver
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = quat_to_matrix(q)
    back = matrix_to_quat(R)
    assert np.allclose(back, [matrix_to_quat(r) for r in R])  # batched and one by one agree
    np.testing.assert_allclose(quat_to_matrix(back), R, atol=1e-12)
    assert np.all(back[:, 3] >= 0)


def test_depth_to_u16():
    d = np.array([0.0, 1.0, np.nan, -1.0, 20.0], np.float32)
    assert depth_to_u16(d, 5000).tolist() == [0, 5000, 0, 0, 65535]


def test_msgdefs_parse():
    from mcap_ros2._dynamic import generate_dynamic

    for name, text in MSGDEFS.items():
        assert name in generate_dynamic(name, text)


def test_video_needs_even_size(tmp_path):
    with pytest.raises(ValueError, match="even"):
        write_video(tmp_path / "x.mp4", np.zeros((2, 5, 6, 3), np.uint8), fps=30)
