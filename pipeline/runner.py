"""The per-frame part of 'silmocap run' (main process): batch solving and everything a frame logs."""
from __future__ import annotations

import logging
import time
from dataclasses import asdict, is_dataclass
from typing import Any, Callable

import numpy as np

from solver import sequence_prior
from solver.names import BONES, JOINT_INDEX, JOINTS, POINTS, SEGMENTS
from solver.observations import Observations
from solver.temporal import FILLED, MISSING, REMOVED, REPLACED, TemporalOptions, temporal_pass

from .log import REPROJECTION_RGBA, LogWriter, Overlay, side_color
from .process import frame_delay_hook, frame_diagnostics
from .session import Session, frame_time_ns

logger = logging.getLogger(__name__)

_SKELETON_RGBA = (0.7, 0.7, 0.7, 0.8)
_BONE_INDEX = np.array([(JOINT_INDEX[a], JOINT_INDEX[b]) for a, b in BONES])


def overlay_of(camera_index: int, obs: Observations, features: Any, reprojected_px: "np.ndarray | None") -> Overlay:
    """What to draw over one view: skeleton branches, the labelled centre lines and points, the reprojection.

    Parameters
    ----------
    camera_index : int
        The view's index in ``obs.cameras``.
    obs : Observations
        One frame (the labeller's output).
    features : ViewFeatures or None
        The view's unlabelled features (skeleton branches).
    reprojected_px : (15, 2) float64 or None
        The solved joints projected into the view.
    """
    lines = [(np.asarray(b, float), _SKELETON_RGBA) for b in (getattr(features, "skeleton_px", ()) or ())]
    line_lists, points, texts = [], [], []
    seg = obs.segments_px[0, camera_index]  # (8, 2, 2)
    for s, name in enumerate(SEGMENTS):
        if np.all(np.isfinite(seg[s])):
            line_lists.append((seg[s], side_color(name)))
            texts.append((seg[s].mean(axis=0), name, side_color(name)))
    pts = obs.points_px[0, camera_index]
    for p, name in enumerate(POINTS):
        if np.all(np.isfinite(pts[p])):
            points.append((pts[p][None], side_color(name)))
            texts.append((pts[p] + (6.0, -6.0), name, side_color(name)))
    if reprojected_px is not None:
        line_lists.append((reprojected_px[_BONE_INDEX].reshape(-1, 2), REPROJECTION_RGBA))
    return Overlay(lines=lines, line_lists=line_lists, points=points, texts=texts)


def exchange_sides(poses: Any, swapped: np.ndarray) -> Any:
    """``poses`` with the joints (and the reasons, their side words exchanged too) of the pairs
    flagged in ``swapped`` (F, 2) bool (arms, legs; :func:`solver.temporal.repair_swaps`)
    exchanged left / right. Diagnostics stay the solver's."""
    import dataclasses

    from solver.temporal import exchange_reasons, swap_permutation

    perm = swap_permutation(swapped)
    joints = np.take_along_axis(np.asarray(poses.joints_m), perm[..., None], axis=1)
    return dataclasses.replace(poses, joints_m=joints, reasons=exchange_reasons(poses.reasons, perm))


_PAIR_OF_KIND = {"arm": 0, "leg": 1}


def _exchange_refs(ref_m: np.ndarray, ref_t: np.ndarray, exchanged: np.ndarray, perm: np.ndarray) -> "tuple[np.ndarray, np.ndarray]":
    """The swap repair's references (``ref_m`` (15, 3) metres, ``ref_t`` (15,) seconds) in the
    labels of a re-decision that exchanged the joints' sides (``perm`` (15,) int, each joint's
    partner) in some frames: ``exchanged`` (15,) bool, the joint's reference came from one of
    them. Per joint, the later of its own reference (if not exchanged) and its partner's (if
    exchanged); none (NaN, -inf) when neither is."""
    own_ok = ~exchanged
    par_ok = exchanged[perm]
    t_own = np.where(own_ok, ref_t, -np.inf)
    t_par = np.where(par_ok, ref_t[perm], -np.inf)
    take_par = t_par > t_own
    ref = np.where(take_par[:, None], ref_m[perm], np.where(own_ok[:, None], ref_m, np.nan))
    t = np.where(take_par, t_par, t_own)
    return ref, t


def exchange_observation_sides(obs: Observations, pair: int) -> Observations:
    """``obs`` with the left and right limb of ``pair`` (0 arms, 1 legs) exchanged in every view:
    segments, points and their confidences (the labeller's re-decision of earlier frames)."""
    import dataclasses

    seg = np.arange(len(SEGMENTS))
    first = 4 * pair                                   # SEGMENTS: left lower, left upper, right lower, right upper
    seg[first:first + 2], seg[first + 2:first + 4] = seg[first + 2:first + 4].copy(), seg[first:first + 2].copy()
    pts = np.arange(len(POINTS))                       # POINTS: l/r wrist, l/r ankle, navel
    pts[2 * pair], pts[2 * pair + 1] = 2 * pair + 1, 2 * pair
    return dataclasses.replace(obs, segments_px=obs.segments_px[:, :, seg], points_px=obs.points_px[:, :, pts],
                               segment_confidence=obs.segment_confidence[:, :, seg],
                               point_confidence=obs.point_confidence[:, :, pts])


def _held_diagnostic(held: tuple, key: str, shape: tuple) -> np.ndarray:
    """A held frame's (``FrameWriter.held`` entry: its poses and row) solver diagnostic ``key``,
    float64 of ``shape``; NaN when the solver gave none."""
    poses, i = held[3], held[4]
    values = poses.diagnostics.get(key)
    return np.full(shape, np.nan) if values is None else np.asarray(values[i], float)


def _score_dict(score: Any) -> dict:
    if hasattr(score, "to_dict"):
        return dict(score.to_dict())
    if is_dataclass(score):
        return {k: v for k, v in asdict(score).items() if isinstance(v, (int, float, str, bool, np.floating, np.integer))}
    if isinstance(score, dict):
        return dict(score)
    return {"score": score}


class FrameWriter:
    """Collects labelled frames, solves them in batches and writes each frame's topics.

    Parameters
    ----------
    out : LogWriter
    session : Session
    fps : float
    solve : callable
        ``solver.solve``.
    options : SolverOptions
    hull_check : bool
        Carve a visual hull (``pipeline.hull``) per frame and score the skeleton against it.
    progress : tqdm or None
    temporal : TemporalOptions or None
        The temporal pass (:mod:`solver.temporal`: outliers removed, short gaps filled), or None
        for the solver's joints as they are. With it, a solved frame is held until
        ``temporal.lag_frames(1 / fps)`` later frames are solved too (its look-ahead), and
        :meth:`finish` writes the held frames with the windows that are left (one-sided at the end).
    silhouette : SilhouetteOptions or None
        The silhouette check and repair of solved limbs (:func:`solver.silhouette.check_and_repair`,
        from each view's :attr:`pipeline.stages.ViewResult.outside` map) after each batch's solve,
        before the temporal pass; None = the solver's joints as they are. Its per-frame counts go to
        ``/metrics`` under ``"silhouette"``.
    """

    def __init__(self, out: LogWriter, session: Session, fps: float, *, solve: Callable, options: Any,
                 hull_check: bool = False, progress: Any = None, temporal: "TemporalOptions | None" = None,
                 silhouette: Any = None, swaps: Any = None, fills: Any = None) -> None:
        self.out = out
        self.session = session
        self.fps = fps
        self.solve = solve
        self.options = options
        self.hull_check = hull_check
        self.progress = progress
        self.pending: list[tuple[int, list, Any, float, float]] = []
        self.totals: dict[str, float] = {}
        self.cpu_totals: dict[str, float] = {}
        # CPU time of this thread when it last finished writing / collecting: the CPU spent until
        # the next add() is the labelling and the receiving of the views (waiting costs none).
        self._cpu_mark = time.thread_time()
        self.status: dict[str, int] = {"ok": 0, "partial": 0, "failed": 0}
        # The robust torso picks the navel's mirror candidate over consecutive frames; this
        # carries the choice from one batch to the next (solver.sequence_prior).
        self.prior: Any = None
        self.temporal = temporal
        dt = 1.0 / fps if fps and fps > 0 else 1.0 / 30.0
        self._dt = dt
        self.lag = temporal.lag_frames(dt) if temporal is not None else 0
        self._keep = temporal.history_frames(dt) if temporal is not None else 0
        # Solved, not yet written: (frame, views, fo, poses, row in poses, timings, cpu) each.
        self.held: list[tuple[int, list, Any, Any, int, dict, dict]] = []
        # The solver's raw joints of the last frames (history + held), for the temporal windows.
        self._raw_frames: list[int] = []
        self._raw_joints: list[np.ndarray] = []
        self.temporal_counts: dict[str, int] = {"filled": 0, "removed": 0}
        # The temporal pass's fills checked against their own frame (solver.fills.refine_fills).
        self.fills = fills
        self.silhouette = silhouette
        self.silhouette_counts: dict[str, int] = {}
        # The last solved frame before the silhouette check (frame, (15, 3) joints): the steady-limb
        # rule (SilhouetteOptions.steady_speed_m_s) compares each batch's first frame with it.
        self._sil_previous: "tuple[int, np.ndarray] | None" = None
        self._frame_silhouette: dict[int, dict[str, int]] = {}  # held frames' counts, for /metrics
        # Left / right exchanged back across frames (solver.temporal.repair_swaps), its state
        # carried from batch to batch so that the result is the whole sequence's.
        self.swaps = swaps
        self._swap_state: Any = None
        self.swap_counts = {"arms": 0, "legs": 0}
        self._frame_swaps: dict[int, list[str]] = {}
        # Frames whose sides were exchanged after the labeller re-decided them (:meth:`relabel`).
        self.relabel_counts = {"arms": 0, "legs": 0}
        self._frame_relabelled: dict[int, list[str]] = {}

    def mark(self) -> None:
        """Start counting the labelling's CPU from now (e.g. once the workers have started: the
        main process's share of their start-up, the JIT warm-up, is not the first frame's)."""
        self._cpu_mark = time.thread_time()

    def add(self, frame: int, views: list, fo: Any, *, label_s: float) -> None:
        for kind, first in getattr(fo, "relabelled", ()):
            self.relabel(kind, first)
        now = time.thread_time()
        self.pending.append((frame, views, fo, label_s, now - self._cpu_mark))
        self._cpu_mark = now

    def relabel(self, kind: str, first: int) -> None:
        """The labeller re-decided the left / right of ``kind`` ("arm" / "leg"): the frames from
        ``first`` on that this writer still holds carried the exchanged labels. Pending frames get
        their observations exchanged before they are solved; solved, held ones their joints (and
        the temporal pass's and the swap repair's copies of them). Frames already written stay as
        they are: the look-back is bounded by the batch and the temporal lag, like the log's latency.

        A held frame whose pair the swap repair (:func:`solver.temporal.repair_swaps`) already
        exchanged is left as it is (session 6): the repair saw the same mistake against the frames
        before and its joints are already in the re-decided labels; exchanging them again undid
        the repair (upright_8cam_40f_s9909 frames 26-31: the arms swapped in the log, though both
        mechanisms had found the mistake)."""
        import dataclasses

        pair = _PAIR_OF_KIND[kind]
        name = kind + "s"
        n = 0
        for k, (frame, views, fo, label_s, label_cpu) in enumerate(self.pending):
            if frame >= first and dataclasses.is_dataclass(fo):
                fo = dataclasses.replace(fo, observations=exchange_observation_sides(fo.observations, pair))
                self.pending[k] = (frame, views, fo, label_s, label_cpu)
                self._frame_relabelled.setdefault(frame, []).append(name)
                n += 1
        from solver.temporal import swap_permutation

        mask = np.zeros((1, 2), bool)
        mask[0, pair] = True
        perm = swap_permutation(mask)[0]
        held_frames = []
        repaired = [frame for frame, *_ in self.held if frame >= first and name in self._frame_swaps.get(frame, ())]
        for k, (frame, views, fo, poses, i, timings, cpu) in enumerate(self.held):
            if frame >= first and frame not in repaired:
                rows = np.zeros((len(poses.joints_m), 2), bool)
                rows[i, pair] = True
                self.held[k] = (frame, views, fo, exchange_sides(poses, rows), i, timings, cpu)
                held_frames.append(frame)
                self._frame_relabelled.setdefault(frame, []).append(name)
                n += 1
        if held_frames:
            for k, frame in enumerate(self._raw_frames):
                if frame >= first and frame not in repaired:
                    self._raw_joints[k] = self._raw_joints[k][perm]
            if self._swap_state is not None:
                # The repair's references came from the frames just exchanged (the latest
                # determined values): exchanged with them, or the next frames would look swapped.
                # Per joint: its new reference is the later of its own last value if that came
                # from a frame not exchanged, and its partner's if that came from an exchanged one.
                # A joint whose own last value was exchanged away while its partner's came from a
                # frame left as it was (one side last seen in a repaired frame) has no known value
                # in the new labels: it gets none, rather than its partner's (session 6 round 2,
                # walk_4cam_40f_s9555 frames 29-39: the right wrist's reference became the left
                # wrist's repaired value, and the repair then exchanged every later frame).
                st = self._swap_state
                recent = (st.ref_t >= first * self._dt - 1e-9) & ~np.isin(np.round(st.ref_t / self._dt), repaired)
                self._swap_state = dataclasses.replace(st, **dict(zip(("ref_m", "ref_t"), _exchange_refs(st.ref_m, st.ref_t, recent, perm))))
        if self._sil_previous is not None and self._sil_previous[0] >= first:
            # The steady-limb rule compares the next batch with this frame: in the new labels too.
            self._sil_previous = (self._sil_previous[0], self._sil_previous[1][perm])
        self.relabel_counts[name] += n

    def flush(self) -> None:
        """Solve the pending frames together; write, in order, every solved frame past the temporal lag."""
        if self.pending:
            self._solve_pending()
        self._write_held(final=False)

    def finish(self) -> None:
        """Solve the pending frames and write every frame still held (the end of the run, Ctrl-C, an error)."""
        if self.pending:
            self._solve_pending()
        self._write_held(final=True)

    def _solve_pending(self) -> None:
        batch, self.pending = self.pending, []
        obs = Observations.concatenate([fo.observations for _, _, fo, _, _ in batch])
        t0, c0 = time.perf_counter(), time.thread_time()
        prior = self.prior
        poses = self.solve(obs, self.session.rig, self.session.body, options=self.options, prior=prior)
        solve_s = (time.perf_counter() - t0) / len(batch)
        solve_cpu = (time.thread_time() - c0) / len(batch)
        timings, cpu = {"label": 0.0, "solve": solve_s}, {"label": 0.0, "solve": solve_cpu}
        counts: list[dict | None] = [None] * len(batch)
        if self.silhouette is not None:
            from solver.silhouette import check_and_repair

            t1, c1 = time.perf_counter(), time.thread_time()
            rig, body = self.session.rig, self.session.body
            maps = []
            for _, views, _, _, _ in batch:
                by_camera = {v.camera: getattr(v, "outside", None) for v in views}
                maps.append([by_camera.get(c) for c in obs.cameras])

            def solve_fn(o: Observations, independent: bool = False) -> Any:
                return self.solve(o, rig, body, options=self.options, prior=None if independent else prior)

            raw_last = (int(batch[-1][0]), np.array(poses.joints_m[-1], float))
            result = check_and_repair(obs, poses, rig, maps, solve_fn=solve_fn, options=self.silhouette,
                                      previous=self._sil_previous, frame_step_s=self._dt)
            self._sil_previous = raw_last
            poses = result.poses
            counts = [result.frame_counts(i) for i in range(len(batch))]
            for c_ in counts:
                for key, n_ in c_.items():
                    self.silhouette_counts[key] = self.silhouette_counts.get(key, 0) + n_
            timings["silhouette"] = (time.perf_counter() - t1) / len(batch)
            cpu["silhouette"] = (time.thread_time() - c1) / len(batch)
        swapped = None
        if self.swaps is not None:
            from solver.temporal import repair_swaps

            t2, c2 = time.perf_counter(), time.thread_time()
            times = np.array([b[0] for b in batch], float) * self._dt
            swapped, self._swap_state = repair_swaps(poses.joints_m, times, self._swap_state, options=self.swaps)
            if swapped.any():
                poses = exchange_sides(poses, swapped)
            timings["swaps"] = (time.perf_counter() - t2) / len(batch)
            cpu["swaps"] = (time.thread_time() - c2) / len(batch)
        self.prior = sequence_prior(poses, prior)
        for i, (frame, views, fo, label_s, label_cpu) in enumerate(batch):
            if swapped is not None and swapped[i].any():
                pairs = [name for name, on in zip(("arms", "legs"), swapped[i]) if on]
                self._frame_swaps[frame] = pairs
                for name in pairs:
                    self.swap_counts[name] += 1
            self.held.append((frame, views, fo, poses, i, {**timings, "label": label_s},
                              {**cpu, "label": label_cpu}))
            if counts[i] is not None:
                self._frame_silhouette[frame] = counts[i]
            if self.temporal is not None:
                self._raw_frames.append(frame)
                self._raw_joints.append(np.asarray(poses.joints_m[i], float))

    def _write_held(self, *, final: bool) -> None:
        n = len(self.held) if final else len(self.held) - self.lag
        if n <= 0:
            return
        ready, self.held = self.held[:n], self.held[n:]
        joints = reasons = filled = None
        temporal_ms = temporal_cpu = 0.0
        if self.temporal is not None:
            t0, c0 = time.perf_counter(), time.thread_time()
            raw = np.stack(self._raw_joints)  # (B, 15, 3): history, the ready frames, the held ones
            times = np.asarray(self._raw_frames, float) / self.fps
            first = len(self._raw_joints) - len(self.held) - n
            try:
                result = temporal_pass(raw, times, self.session.body, options=self.temporal,
                                       smooth_frames=(first, first + n))
            except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
                # One odd buffer must not stop a long run: its frames keep the solver's joints.
                logger.warning("frames %d-%d: temporal pass failed (%s: %s); the solver's joints are logged",
                               ready[0][0], ready[-1][0], type(exc).__name__, exc)
                result = None
            if result is not None:
                joints = result.joints_m[first:first + n]
                flags = result.flags[first:first + n]
                reasons = [[result.reason(first + k, j) for j in range(len(JOINTS))] for k in range(n)]
                if self.fills is not None:
                    joints, flags, reasons = self._check_fills(result, times, first, ready, reasons)
                # Neck / pelvis / navel again from roots the pass filled (their gaps are the union
                # of their roots' gaps); never where the pass removed a joint on purpose. After the
                # fill check, so that a root fill it dropped derives nothing.
                guess = np.stack([_held_diagnostic(r, "navel_guess_m", (3,)) for r in ready])
                noise = np.array([_held_diagnostic(r, "joint_sigma_m", ()) for r in ready])
                from solver.torso3 import complete_torso

                done = complete_torso(joints, guess, self.session.body, allowed=flags == MISSING, noise_m=noise)
                joints = done.joints_m
                flags = np.where(done.derived, FILLED, flags)
                filled = [[JOINTS[j] for j in np.flatnonzero(np.isin(flags[k], (FILLED, REPLACED)))] for k in range(n)]
            # Keep only what later windows read: the history and the frames still held.
            drop = max(0, len(self._raw_joints) - len(self.held) - self._keep)
            del self._raw_joints[:drop], self._raw_frames[:drop]
            temporal_ms = (time.perf_counter() - t0) / n
            temporal_cpu = (time.thread_time() - c0) / n
        for k, (frame, views, fo, poses, i, timings, cpu) in enumerate(ready):
            extra = None
            if joints is not None:
                timings = {**timings, "temporal": temporal_ms}
                cpu = {**cpu, "temporal": temporal_cpu}
                extra = (joints[k], reasons[k], filled[k], flags[k])
            self._write(i, frame, views, fo, poses, timings, cpu, temporal=extra)
        self._cpu_mark = time.thread_time()

    def _check_fills(self, result: Any, times: np.ndarray, first: int, ready: list, reasons: list) -> tuple:
        """The ready frames' fills refined with their own frame's evidence, or dropped with a reason
        (:func:`solver.fills.refine_fills`); (joints (n, 15, 3), flags (n, 15), reasons) of those frames."""
        from solver.fills import fill_prior_sigma, refine_fills

        n = len(ready)
        fl = np.isin(result.flags, (FILLED, REPLACED))
        prior = fill_prior_sigma(fl, times, end_sigma_m=self.fills.end_sigma_m,
                                 accel_m_s2=self.fills.prior_accel_m_s2)[first:first + n]
        obs = Observations.concatenate([fo.observations for _, _, fo, *_ in ready])
        maps = []
        for _, views, *_ in ready:
            by_camera = {v.camera: getattr(v, "outside", None) for v in views}
            maps.append([by_camera.get(c) for c in obs.cameras])
        fr = refine_fills(result.joints_m[first:first + n], fl[first:first + n], prior, obs, self.session.rig,
                          self.session.body, maps, options=self.fills)
        flags = result.flags[first:first + n].copy()
        flags[fr.dropped & (flags == FILLED)] = MISSING
        flags[fr.dropped & (flags == REPLACED)] = REMOVED
        for k, j in zip(*np.nonzero(fr.dropped)):
            reasons[k][j] = fr.reasons[k, j]
        return fr.joints_m, flags, reasons

    def _write(self, i: int, frame: int, views: list, fo: Any, poses: Any, timings: dict, cpu: dict,
               *, temporal: "tuple | None" = None) -> None:
        out, rig = self.out, self.session.rig
        t_ns = frame_time_ns(frame, self.fps)
        t0, c0 = time.perf_counter(), time.thread_time()
        joints, reasons, filled = poses.joints_m[i], list(poses.reasons[i]), ()
        if temporal is not None:
            # The temporal pass's joints; a removed joint's reason says so, a filled one is listed.
            joints, why, filled, flags = temporal
            reasons = [w or r for w, r in zip(why, reasons)]
        doc = out.write_pose(frame, t_ns, joints, reasons, poses.posture[i], filled=filled)
        self.status[doc["status"]] += 1
        sil_counts = self._frame_silhouette.pop(frame, None)
        frame_obs = fo.observations
        reproj = rig.project(joints)  # (C, 15, 2)
        for c, v in enumerate(views):
            out.write_mask(v.camera, t_ns, v.mask_png)
            if v.jpeg is not None:
                out.write_image(v.camera, t_ns, v.jpeg)
            overlay = overlay_of(c, frame_obs, v.features, reproj[c])
            note = f"{v.camera}  frame {frame}  silhouette {v.area_px} px, quality {v.quality:.2f}" + (f": {v.reason}" if v.reason else "")
            overlay = Overlay(lines=overlay.lines, line_lists=overlay.line_lists, points=overlay.points,
                              texts=[*overlay.texts, (np.array([8.0, rig[v.camera].size[1] - 12.0]), note, (1.0, 1.0, 1.0, 1.0))])
            out.write_annotations(v.camera, t_ns, overlay)
        stage = {k: float(sum(v.timings_s.get(k, 0.0) for v in views)) for k in ("decode", "segmentation", "centerline", "encode")}
        stage.update(timings)
        cpu_s = {k: float(sum(v.cpu_s.get(k, 0.0) for v in views)) for k in ("segmentation", "centerline", "encode")}
        cpu_s.update(cpu)
        figures: dict[str, Any] = {
            "timings_s": stage,
            "cpu_s": cpu_s,
            "solver": frame_diagnostics(poses.diagnostics, i),
            "views": {v.camera: {"area_px": v.area_px, "quality": v.quality, "reason": v.reason} for v in views},
            "labelling": {"cost": float(getattr(fo, "cost", float("nan"))), "reasons": list(getattr(fo, "reasons", ())),
                          "relabelled": self._frame_relabelled.pop(frame, [])},
        }
        if sil_counts is not None:
            figures["silhouette"] = sil_counts
        exchanged = self._frame_swaps.pop(frame, None)
        if self.swaps is not None:
            figures["left_right_exchanged"] = exchanged or []
        if temporal is not None:
            figures["temporal"] = {"filled": int(np.isin(temporal[3], (FILLED, REPLACED)).sum()),
                                   "removed": int(np.isin(temporal[3], (REMOVED, REPLACED)).sum())}
            for key, n_joints in figures["temporal"].items():
                self.temporal_counts[key] += n_joints
        if self.hull_check:
            from . import hull

            th, ch = time.perf_counter(), time.thread_time()
            masks = [v.mask(rig[v.camera].size[0]) for v in views]
            points = hull.carve_visual_hull(masks, rig)
            score = _score_dict(hull.score_skeleton(points, joints, self.session.body))
            figures["hull"] = score
            stage["hull"] = time.perf_counter() - th
            cpu_s["hull"] = time.thread_time() - ch
            out.write_hull(frame, t_ns, points, score)
        stage["log"] = time.perf_counter() - t0 - stage.get("hull", 0.0)
        # The log's own CPU up to here (the /metrics message and the chunk flush that follow are
        # counted in the next frame's collecting time).
        cpu_s["log"] = time.thread_time() - c0 - cpu_s.get("hull", 0.0)
        out.write_metrics(frame, t_ns, figures)
        out.end_frame()
        cpu_s["log"] = time.thread_time() - c0 - cpu_s.get("hull", 0.0)  # the totals count all of it
        for k, v in stage.items():
            self.totals[k] = self.totals.get(k, 0.0) + v
        for k, v in cpu_s.items():
            self.cpu_totals[k] = self.cpu_totals.get(k, 0.0) + v
        if self.progress is not None:
            self.progress.update(1)
        frame_delay_hook(frame)

    def summary(self) -> str:
        n = sum(self.status.values())
        parts = ", ".join(f"{k} {v}" for k, v in self.status.items())
        per = ", ".join(f"{k} {1000 * v / max(n, 1):.1f}" for k, v in self.totals.items())
        cpu = ", ".join(f"{k} {1000 * v / max(n, 1):.1f}" for k, v in self.cpu_totals.items())
        if self.silhouette is not None:
            sc = self.silhouette_counts
            repaired = {k[len("repaired_"):]: n for k, n in sc.items() if k.startswith("repaired_")}
            kinds = ", ".join(f"{k} {n}" for k, n in repaired.items() if n)
            parts += (f"; silhouette check: {sc.get('checked', 0)} limbs checked, {sum(repaired.values())} repaired"
                      f"{f' ({kinds})' if kinds else ''}, {sc.get('nulled', 0)} nulled, "
                      f"{sc.get('torso_nulled', 0)} torso joints nulled")
        if self.swaps is not None and any(self.swap_counts.values()):
            parts += "; left / right exchanged back in " + ", ".join(
                f"{n} frames ({k})" for k, n in self.swap_counts.items() if n)
        if any(self.relabel_counts.values()):
            parts += "; left / right re-decided afterwards in " + ", ".join(
                f"{n} frames ({k})" for k, n in self.relabel_counts.items() if n)
        if self.temporal is not None:
            parts += (f"; temporal pass: {self.temporal_counts['filled']} joints filled, "
                      f"{self.temporal_counts['removed']} removed as outliers")
        return (f"frames: {parts}; ms per frame (summed over cameras, across processes): {per}; "
                f"CPU ms per frame: {cpu}")
