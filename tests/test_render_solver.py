"""Solving a rendered session's truth/observations reproduces its truth joints (CONTRACT.md)."""
from __future__ import annotations

import numpy as np
import pytest

import solver
from data_tools.scenarios import SCENARIOS
from data_tools.session_render import RenderOptions, plan_session
from solver.observations import observations_from_json, observations_to_json

solve = getattr(solver, "solve", None)


@pytest.mark.skipif(solve is None, reason="solver.solve is not available yet")
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_solving_the_truth_observations_reproduces_the_truth_joints(scenario):
    plan = plan_session(RenderOptions(scenario=scenario, n_frames=60, n_cameras=4, size=(320, 240), seed=21),
                        with_room=False)
    # Through the contract's JSON, as a user of truth/observations.json would read it.
    obs = observations_from_json(observations_to_json(plan.observations()), cameras=plan.rig.names)
    poses = solve(obs, plan.rig, plan.body)
    err = np.linalg.norm(poses.joints_m - plan.joints_m, axis=-1)
    assert np.all(np.isfinite(err)), "some joints were not solved"
    # Including the frames that blend one part of `mixed` into the next: they pass from one torso
    # case to another through the exactly upright pose, never mixing two cases' parameters.
    assert err.max() < 1e-6, f"max joint error {err.max():.3g} m in frame {int(np.argmax(err.max(1)))}"
