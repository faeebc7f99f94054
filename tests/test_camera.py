import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from data_tools.synthetic import make_camera, random_rig
from solver.camera import Camera, Rig, rodrigues, rodrigues_vector
from solver.errors import InputError


@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_rodrigues_round_trip(v):
    R = rodrigues(np.array(v))
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.allclose(rodrigues(rodrigues_vector(R)), R, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_project_undistort_round_trip(seed):
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, 4)
    pts = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 2.0], (50, 3))
    px = rig.project(pts)
    for cam, p in zip(rig.cameras, px):
        xy = cam.undistort(p)
        pc = cam.world_to_camera(pts)
        assert np.allclose(xy, pc[:, :2] / pc[:, 2:], atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_triangulate_and_planes_exact(seed):
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, 5)
    a = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 2.0], (20, 3))
    b = a + rng.normal(0, 0.3, (20, 3))
    x, views, rms = rig.triangulate(rig.project(a))
    assert np.allclose(x, a, atol=1e-9) and np.all(views == 5) and np.all(rms < 1e-9)
    n, d = rig.segment_planes(rig.project(a), rig.project(b))
    assert np.allclose(np.einsum("cfi,fi->cf", n, a), d, atol=1e-9)
    assert np.allclose(np.einsum("cfi,fi->cf", n, b), d, atol=1e-9)


def test_missing_views_give_nan_not_error():
    rig = random_rig(np.random.default_rng(1), 3)
    px = rig.project(np.array([[0.0, 0.0, 1.0]]))
    px[1:] = np.nan
    x, views, _ = rig.triangulate(px)
    assert np.isnan(x).all() and views[0] == 1
    n, _ = rig.cameras[0].segment_planes(px[0], px[0])
    assert np.isnan(n).all()


def test_rig_orders_cameras_by_number_and_round_trips():
    cams = [make_camera(f"c{i}", np.array([3.0 * np.cos(i), 3.0 * np.sin(i), 1.5]), np.zeros(3)) for i in range(12)]
    tables = {f"cam_{i}": c.to_dict() for i, c in enumerate(cams)}
    shuffled = dict(sorted(tables.items()))  # string order: cam_0, cam_1, cam_10, cam_11, cam_2 ...
    rig = Rig.from_dict(shuffled)
    assert rig.names == tuple(f"c{i}" for i in range(12))
    again = Rig.from_dict(rig.to_dict())
    assert np.allclose(again.centers, rig.centers)


@pytest.mark.parametrize("mutate, words", [
    (lambda t: t.pop("matrix"), "lacks matrix"),
    (lambda t: t.update(rotaton=[0, 0, 0]), "unknown key 'rotaton'"),
    (lambda t: t.update(translation=[0, 0]), "translation has shape"),
])
def test_bad_calibration_names_key(mutate, words):
    table = make_camera("c0", np.array([3.0, 0, 1.5]), np.zeros(3)).to_dict()
    mutate(table)
    with pytest.raises(InputError, match=words) as info:
        Rig.from_dict({"cam_0": table}, source="x/calibration.toml")
    assert str(info.value).startswith("x/calibration.toml: [cam_0]")
