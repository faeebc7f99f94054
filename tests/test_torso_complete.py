"""The torso from incomplete or filled-in roots (solver.torso3): exact on exact data, bounded on
noisy data, nothing built on roots that do not fit the body model."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY
from solver import Body
from solver.names import JOINT_INDEX as J
from solver.torso3 import CompletionOptions, ThreeRootOptions, complete_torso, solve_three_roots

ROOTS = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")
DERIVED = [J["neck"], J["pelvis"], J["navel"]]
NAVEL = CompletionOptions(navel=True)

bodies = st.builds(
    lambda ua, ul, h1, h2, sw, hw: Body(upper_arm=ua, lower_arm=0.26, upper_leg=ul, lower_leg=0.42, chest_height=h1,
                                        waist_height=h2, shoulder_width=sw, hip_width=hw),
    st.floats(0.24, 0.36), st.floats(0.36, 0.50), st.floats(0.26, 0.40), st.floats(0.14, 0.26),
    st.floats(0.30, 0.44), st.floats(0.15, 0.26))


def _poses(seed: int, posture: str, n: int, body: Body = DEFAULT_BODY) -> np.ndarray:
    params, _ = sample_poses(body, n, np.random.default_rng(seed), posture)
    return forward(body, params)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), posture=st.sampled_from(["twisted", "lateral", "upright", "mixed"]), body=bodies)
def test_complete_torso_exact(seed, posture, body):
    """Neck, pelvis, navel removed from exact joints come back exactly (navel guess exact)."""
    truth = _poses(seed, posture, 12, body)
    x = truth.copy()
    x[:, DERIVED] = np.nan
    done = complete_torso(x, truth[:, J["navel"]], body, completion=NAVEL)
    assert done.derived[:, DERIVED].all()
    assert not done.derived[:, [J[r] for r in ROOTS]].any()
    assert np.abs(done.joints_m - truth).max() < 1e-6


@pytest.mark.parametrize("posture", ["twisted", "lateral", "upright"])
def test_complete_torso_noisy_is_bounded(posture):
    """3 mm noise on the roots, 9 mm on the guess: midpoints within the roots' error, the navel within
    a few centimetres (measured p95 14-23 mm, max 25-41 mm over 400 poses)."""
    rng = np.random.default_rng(7)
    truth = _poses(3, posture, 300)
    x = truth.copy()
    x[:, DERIVED] = np.nan
    r = [J[n] for n in ROOTS]
    x[:, r] += rng.normal(0.0, 0.003, (300, 4, 3))
    guess = truth[:, J["navel"]] + rng.normal(0.0, 0.009, (300, 3))
    done = complete_torso(x, guess, DEFAULT_BODY, noise_m=np.full(300, 0.003), completion=NAVEL)
    assert done.derived[:, DERIVED].mean() > 0.95
    err = np.linalg.norm(done.joints_m - truth, axis=-1)
    root_err = err[:, r]
    for mid, pair in (("neck", [0, 1]), ("pelvis", [2, 3])):
        ok = done.derived[:, J[mid]]
        assert np.all(err[ok, J[mid]] <= root_err[ok][:, pair].max(1) + 1e-12)
    nav = err[done.derived[:, J["navel"]], J["navel"]]
    assert np.percentile(nav, 95) < 0.035 and nav.max() < 0.08


def test_complete_torso_builds_nothing_on_roots_off_the_model():
    truth = _poses(5, "mixed", 40)
    x = truth.copy()
    x[:, DERIVED] = np.nan
    # Frames 0-9: a shoulder 6 cm off (width wrong); 10-19: the hips 20 cm low (trunk stretched).
    line = truth[:10, J["left_shoulder"]] - truth[:10, J["right_shoulder"]]
    x[:10, J["left_shoulder"]] += 0.06 * line / np.linalg.norm(line, axis=-1, keepdims=True)
    x[10:20, [J["left_hip"], J["right_hip"]]] -= np.array([0.0, 0.0, 0.2])
    done = complete_torso(x, truth[:, J["navel"]], DEFAULT_BODY, completion=NAVEL)
    d = done.derived
    assert not d[:10, J["neck"]].any() and not d[:20, J["navel"]].any()
    assert d[:10, J["pelvis"]].all()          # the hips still fit their own model width
    assert not d[10:20, [J["neck"], J["pelvis"]]].any()  # both pairs known: the trunk must fit too
    assert d[20:, DERIVED].all()
    assert np.all(np.isnan(done.joints_m[~d & np.isnan(x).any(-1)]))


def test_complete_torso_respects_allowed_and_known_joints():
    truth = _poses(6, "upright", 10)
    x = truth.copy()
    x[:, DERIVED] = np.nan
    x[3, J["right_hip"]] = np.nan     # pelvis and navel of frame 3 cannot be derived
    x[5, J["neck"]] = truth[5, J["neck"]] + 0.01  # a known joint is never replaced
    allowed = np.ones(x.shape[:2], bool)
    allowed[2, J["neck"]] = False     # e.g. removed on purpose by the temporal pass
    done = complete_torso(x, truth[:, J["navel"]], DEFAULT_BODY, allowed=allowed, completion=NAVEL)
    assert not done.derived[2, J["neck"]] and np.all(np.isnan(done.joints_m[2, J["neck"]]))
    assert not done.derived[3, J["pelvis"]] and not done.derived[3, J["navel"]]
    assert done.derived[3, J["neck"]]
    assert not done.derived[5, J["neck"]]
    assert np.array_equal(done.joints_m[5, J["neck"]], x[5, J["neck"]])


def test_complete_torso_navel_off_by_default():
    truth = _poses(8, "mixed", 10)
    x = truth.copy()
    x[:, DERIVED] = np.nan
    done = complete_torso(x, truth[:, J["navel"]], DEFAULT_BODY)
    assert done.derived[:, [J["neck"], J["pelvis"]]].all() and not done.derived[:, J["navel"]].any()
    assert np.all(np.isnan(done.joints_m[:, J["navel"]]))


def test_complete_torso_without_any_frame():
    done = complete_torso(np.zeros((0, 15, 3)), np.zeros((0, 3)), DEFAULT_BODY)
    assert done.joints_m.shape == (0, 15, 3) and done.derived.shape == (0, 15)


# -- three roots ----------------------------------------------------------------------------------

@pytest.mark.parametrize("missing", ROOTS)
def test_three_roots_exact_where_emitted(missing):
    """One root unknown, exact data and guess: what is emitted is exact; and it is emitted often
    enough to matter (the navel in >= 30 %, the root itself where its elbow / knee fixes it)."""
    truth = _poses(11, "upright", 200)
    x = truth.copy()
    x[:, J[missing]] = np.nan
    x[:, DERIVED] = np.nan
    sol = solve_three_roots(x, truth[:, J["navel"]], np.full(200, 0.05), DEFAULT_BODY,
                            ThreeRootOptions(enabled=True))
    assert np.all(sol.missing == ROOTS.index(missing))
    got = np.all(np.isfinite(sol.navel_m), -1)
    assert got.mean() > 0.3
    assert np.abs(sol.navel_m[got] - truth[got, J["navel"]]).max() < 1e-6
    rg = np.all(np.isfinite(sol.root_m), -1)
    assert rg.any() and np.all(got[rg])
    assert np.abs(sol.root_m[rg] - truth[rg, J[missing]]).max() < 1e-6
    # Every frame not emitted says why.
    assert np.all(sol.reason[~got] != "") and np.all(sol.reason[got] == "")
    assert np.all(sol.root_reason[~rg] != "")


def test_three_roots_noisy_bounded_and_off_by_default():
    rng = np.random.default_rng(2)
    truth = _poses(12, "mixed", 300)
    x = truth.copy()
    x[:, J["right_shoulder"]] = np.nan
    x[:, DERIVED] = np.nan
    known = [J[n] for n in ("left_shoulder", "left_hip", "right_hip")]
    x[:, known] += rng.normal(0.0, 0.003, (300, 3, 3))
    guess = truth[:, J["navel"]] + rng.normal(0.0, 0.02, (300, 3))
    assert np.all(np.isnan(solve_three_roots(x, guess, np.full(300, 0.05), DEFAULT_BODY).navel_m))
    sol = solve_three_roots(x, guess, np.full(300, 0.05), DEFAULT_BODY, ThreeRootOptions(enabled=True),
                            noise_m=np.full(300, 0.003))
    got = np.all(np.isfinite(sol.navel_m), -1)
    assert got.mean() > 0.2
    err = np.linalg.norm(sol.navel_m[got] - truth[got, J["navel"]], axis=-1)
    assert np.percentile(err, 95) < 0.06
    rg = np.all(np.isfinite(sol.root_m), -1)
    if rg.any():
        assert np.linalg.norm(sol.root_m[rg] - truth[rg, J["right_shoulder"]], axis=-1).max() < 0.05


def test_three_roots_other_frames_untouched():
    truth = _poses(13, "mixed", 6)
    x = truth.copy()
    x[0, J["left_hip"]] = np.nan                      # three roots
    x[1, [J["left_hip"], J["right_hip"]]] = np.nan    # two: not this function's
    sol = solve_three_roots(x, truth[:, J["navel"]], np.full(6, 0.05), DEFAULT_BODY, ThreeRootOptions(enabled=True))
    assert list(sol.missing) == [2, -1, -1, -1, -1, -1]
    assert np.all(np.isnan(sol.navel_m[1:])) and np.all(sol.reason[1:] == "")


# -- in the runner, after the temporal pass ----------------------------------------------------------

@pytest.mark.parametrize("fill_check", [False, True])
def test_runner_derives_the_torso_of_roots_the_temporal_pass_filled(fill_check):
    """Shoulder gaps of 5 frames each, overlapping: the temporal pass fills both shoulders (gaps <= 6
    frames at 30 fps) but not the neck / navel (8 frames); the runner derives them from the filled
    shoulders and lists them as filled (the navel only with ``CompletionOptions.navel``, off by
    default). (The old runner leaves them null.) Also with the fill check (``silmocap run``'s
    default), which ran after the derivation and threw the derived joints away."""
    import types

    from solver.fills import FillOptions

    from data_tools.synthetic import random_rig
    from pipeline.log import pose_message
    from pipeline.runner import FrameWriter
    from solver.observations import Observations
    from solver.pose import Poses
    from solver.temporal import TemporalOptions

    fps, F = 30.0, 40
    pose = _poses(21, "upright", 1)[0]
    t = np.arange(F) / fps
    truth = pose[None] + (0.5 * t)[:, None, None] * np.array([1.0, 0.3, 0.0])  # 0.5 m/s, straight
    x = truth.copy()
    x[10:15, J["left_shoulder"]] = np.nan
    x[13:18, J["right_shoulder"]] = np.nan
    x[10:18, [J["neck"], J["navel"]]] = np.nan

    def solve(obs, rig, body, *, options, prior):
        f = np.asarray(obs.frames)
        reasons = np.where(np.isnan(x[f]).any(-1), "left_shoulder unknown", "").astype(object)
        diag = {"navel_guess_m": truth[f, J["navel"]], "joint_sigma_m": np.full(f.size, 0.002)}
        return Poses(f, x[f], reasons, np.full(f.size, "upright", object), diag)

    class Out:
        def __init__(self):
            self.poses = []

        def write_pose(self, frame, t_ns, joints_m, reasons, posture, *, filled=()):
            doc = pose_message(frame, t_ns, joints_m, reasons, posture, filled=filled)
            self.poses.append(doc)
            return doc

        def write_metrics(self, frame, t_ns, figures):
            pass

        def end_frame(self):
            pass

    rig = random_rig(np.random.default_rng(1), 3)
    out = Out()
    w = FrameWriter(out, types.SimpleNamespace(rig=rig, body=DEFAULT_BODY), fps, solve=solve, options=None,
                    temporal=TemporalOptions(), fills=FillOptions() if fill_check else None)
    w.prior = None
    for f in range(F):
        w.add(f, [], types.SimpleNamespace(observations=Observations.empty(rig.names, np.array([f]))), label_s=0.0)
        if len(w.pending) >= 16:
            w.flush()
    w.finish()
    for f in range(10, 18):
        d = out.poses[f]
        for name in ("left_shoulder", "right_shoulder", "neck"):
            v = d["joints"][name]
            assert v is not None, (f, name)
            assert np.linalg.norm(np.array([v["x"], v["y"], v["z"]]) - truth[f, J[name]]) < 2e-3, (f, name)
        assert "neck" in set(d["filled"]) and d["joints"]["navel"] is None
