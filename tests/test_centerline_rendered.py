"""End to end on a short rendered session (truth masks): centre lines -> labeller -> solver."""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    render = pytest.importorskip("data_tools.session_render")
    out = tmp_path_factory.mktemp("render") / "tpose"
    render.render_session(out, render.RenderOptions(scenario="tpose", n_cameras=4, n_frames=2, seed=3,
                                                    frames_format="png"), force=True)
    return out


def test_rendered_tpose_end_to_end(session):
    from bench.bench_observe import evaluate

    r = evaluate(session, None)
    assert r["frames"] == 2
    assert r["angle_med"] < 2.0            # centre lines against the projected truth axes
    assert r["view_swaps"] == 0.0 and r["swap_frames"] == 0.0
    assert r["determined"] >= 0.7
    assert r["mean_mm"] < 60.0 and np.isfinite(r["p95_mm"])
