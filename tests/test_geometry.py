import numpy as np

from i2pbench.geometry import backproject_depth, invert_rigid, project_points, transform_points, voxel_barycentres
from i2pbench.types import Intrinsics

K = Intrinsics(585.0, 585.0, 320.0, 240.0)


def test_backproject_hand_case():
    depth = np.zeros((480, 640), np.float32)
    depth[240, 320] = 2.0  # principal point
    depth[100, 50] = 1.17  # row 100, col 50
    pts, rc = backproject_depth(depth, K)
    order = np.argsort(rc[:, 0])
    pts, rc = pts[order], rc[order]
    assert rc.tolist() == [[100, 50], [240, 320]]
    # x = (col - cx) z / fx, y = (row - cy) z / fy, with the integer row (not the reference's float division)
    assert np.allclose(pts[0], [(50 - 320) * 1.17 / 585, (100 - 240) * 1.17 / 585, 1.17], atol=1e-6)
    assert np.allclose(pts[1], [0, 0, 2.0])


def test_project_inverts_backproject():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 5, (480, 640)).astype(np.float32)
    pts, rc = backproject_depth(depth, K, stride=7)
    px, front = project_points(pts, K)
    assert front.all()
    assert np.allclose(px[:, 0], rc[:, 1], atol=1e-3) and np.allclose(px[:, 1], rc[:, 0], atol=1e-3)


def test_rigid_inverse_and_transform():
    a = np.radians(30)
    t = np.eye(4)
    t[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    t[:3, 3] = [1, 2, 3]
    assert np.allclose(invert_rigid(t) @ t, np.eye(4))
    assert np.allclose(transform_points(t, np.array([[1.0, 0, 0]])), [[1 + np.cos(a), 2 + np.sin(a), 3]])


def test_voxel_barycentres_hand_case():
    pts = np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.02],  # one voxel of 2.5 cm -> (0.015, 0.015, 0.015)
                    [0.03, 0.0, 0.0],                         # the next voxel along x
                    [-0.01, 0.0, 0.0]])                       # negative side
    out = voxel_barycentres(pts, 0.025)
    assert np.allclose(out, [[-0.01, 0, 0], [0.015, 0.015, 0.015], [0.03, 0, 0]], atol=1e-7)
    # frame-wise lists give exactly the barycentre of all points
    split = voxel_barycentres([pts[:1], pts[1:]], 0.025)
    assert np.allclose(split, out, atol=1e-7)
    assert voxel_barycentres(np.zeros((0, 3)), 0.025).shape == (0, 3)
