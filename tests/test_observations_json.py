import json

import numpy as np
import pytest

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, exact_observations, random_rig
from solver.errors import InputError
from solver.observations import observations_from_json, observations_to_json


def _obs():
    rng = np.random.default_rng(3)
    rig = random_rig(rng, 4)
    params, _ = sample_poses(DEFAULT_BODY, 5, rng)
    obs = exact_observations(rig, forward(DEFAULT_BODY, params), clip_to_image=True)
    return rig, obs


def test_json_round_trip_through_text():
    rig, obs = _obs()
    doc = json.loads(json.dumps(observations_to_json(obs)))
    back = observations_from_json(doc, cameras=rig.names)
    assert back.cameras == obs.cameras and np.array_equal(back.frames, obs.frames)
    assert np.array_equal(np.isnan(back.segments_px), np.isnan(obs.segments_px))
    assert np.allclose(np.nan_to_num(back.segments_px), np.nan_to_num(obs.segments_px))
    assert np.allclose(np.nan_to_num(back.points_px), np.nan_to_num(obs.points_px))


def test_missing_items_are_nan():
    doc = {"frames": [{"frame": 4, "views": {"a": {"segments": {"left_lower_arm": [[1, 2], [3, 4]], "left_upper_arm": []},
                                                   "points": {"navel": [5, 6]}}}}]}
    obs = observations_from_json(doc)
    assert obs.cameras == ("a",) and obs.frames.tolist() == [4]
    assert np.isfinite(obs.segments_px[0, 0, 0]).all() and np.isnan(obs.segments_px[0, 0, 1:]).all()
    assert obs.segment_confidence[0, 0, 0] == 1.0 and obs.segment_confidence[0, 0, 1] == 0.0


@pytest.mark.parametrize("doc, words", [
    ({"frame": []}, "no \"frames\" list"),
    ({"frames": [{"frame": 0, "views": {"a": {"segments": {"left_forearm": [[0, 0], [1, 1]]}}}}]}, "unknown segment 'left_forearm'"),
    ({"frames": [{"frame": 0, "views": {"a": {"segments": {"left_lower_arm": [[3, 3], [3, 3]]}}}}]}, "coincident ends"),
    ({"frames": [{"frame": 0, "views": {"a": {"points": {"navel": [1, 2, 3]}}}}]}, "has shape"),
    ({"frames": [{"frame": 0, "views": {}}, {"frame": 0, "views": {}}]}, "appears twice"),
    ({"frames": [{"frame": 0, "views": {"zz": {}}}]}, "camera 'zz', which the calibration lacks"),
])
def test_bad_documents_name_the_problem(doc, words):
    with pytest.raises(InputError, match=words):
        observations_from_json(doc, source="obs.json", cameras=("a",))
