"""silmocap review: what a log holds, for a person.

  silmocap review OUT.mcap                      summary: frames, time span, status / posture counts,
                                                per-joint coverage, residual and timing medians,
                                                hull-check flags
  silmocap review OUT.mcap --frame N            one frame: every joint's coordinates or reason,
                                                posture, that frame's metrics
  silmocap review OUT.mcap --plot FILE.png      joint trajectories, status / posture strip, residuals
  silmocap review OUT.mcap --overlay CAM --frame N -o FILE.png
                                                centre lines, points and labels over the logged image
                                                (or mask; or the session's video with --session)
  silmocap review OUT.mcap --truth SESSION      errors against a rendered session's truth/joints.json
                                                (or --truth OTHER.json: another run's JSON export)

A log whose writing was interrupted is read up to where it ends, with a warning.

Examples:
  silmocap review run.mcap | less -S
  silmocap review run.mcap --frame 12 --overlay cam1 -o cam1_12.png
  silmocap review run.mcap --truth /tmp/sess --plot run.png
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .run import add_output_flags

    parser.add_argument("log", type=Path, metavar="OUT.mcap", help="a log written by 'silmocap run' or 'solve'")
    g = parser.add_argument_group("what to show (combine freely; default: the whole-log summary)")
    g.add_argument("--frame", type=int, default=None, metavar="N",
                   help="show frame N (the frame index, as in the summary): joints in metres or why null, "
                        "each view's silhouette and reason, the frame's metrics")
    g.add_argument("--truth", type=Path, default=None, metavar="SESSION",
                   help="errors in mm per joint against SESSION/truth/joints.json (a rendered session), or "
                        "against a joints JSON file of that layout (e.g. another log's 'silmocap export --format json')")
    g = parser.add_argument_group("pictures (PNG)")
    g.add_argument("--plot", type=Path, default=None, metavar="FILE.png",
                   help="write a 1400x1100 PNG: joint x, y, z over time, status / posture strip, residuals")
    g.add_argument("--overlay", default=None, metavar="CAMERA",
                   help="draw frame N of CAMERA: centre lines, points, labels, mask outline, solved skeleton "
                        "(needs --frame N and -o FILE.png)")
    g.add_argument("-o", "--output", type=Path, default=None, metavar="FILE.png", help="the --overlay's PNG file (no default: required with --overlay)")
    g.add_argument("--session", type=Path, default=None, metavar="SESSION",
                   help="the session folder whose video / frames the overlay is drawn over when the log "
                        "has no images (default: over the logged mask)")
    g.add_argument("--force", action="store_true", help="overwrite existing PNG files (default: refuse)")
    add_output_flags(parser)


# -- text tables ------------------------------------------------------------------------------------
def table(headers: Sequence[str], rows: Sequence[Sequence[object]], *, indent: str = "  ") -> str:
    """A fixed-width text table; numbers right-aligned, text left-aligned."""
    cells = [[str(h) for h in headers]] + [["" if c is None else str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    numeric = [all(_is_num(r[i]) for r in cells[1:] if r[i] not in ("", "-")) and len(cells) > 1 for i in range(len(headers))]
    out = []
    for k, r in enumerate(cells):
        parts = [c.rjust(w) if numeric[i] and k > 0 else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))]
        out.append(indent + "  ".join(parts).rstrip())
        if k == 0:
            out.append(indent + "  ".join("-" * w for w in widths))
    return "\n".join(out)


def _is_num(s: str) -> bool:
    try:
        float(s.rstrip("%").replace(" ms", "").replace(" mm", ""))
        return True
    except ValueError:
        return False


def _clip(text: str, n: int = 72) -> str:
    """``text`` cut to ``n`` characters for a summary table (``--frame N`` shows it whole)."""
    return text if len(text) <= n else text[: n - 3] + "..."


def _f(v: float, fmt: str = ".3f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, fmt)


def _median(a: np.ndarray) -> float:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else math.nan


def _is_timing(name: str) -> bool:
    n = name.lower()
    return "timing" in n or n.endswith("_s") or n.endswith("_ms") or "time" in n.split(".")[-1]


# -- summary ----------------------------------------------------------------------------------------
def summary_text(contents) -> str:
    """The whole-log summary (see the module docstring)."""
    from pipeline.export import frame_rate
    from solver.names import JOINTS, POSTURES

    p = contents.poses
    F = p.n_frames
    lines = [f"log: {contents.path}" + ("  (TRUNCATED: writing was interrupted)" if contents.truncated else "")]
    fps = frame_rate(p)
    lines.append(f"frames: {F} (index {int(p.frames.min())}..{int(p.frames.max())}), "
                 f"time {p.times_s.min():.3f}..{p.times_s.max():.3f} s "
                 f"({p.times_s.max() - p.times_s.min():.3f} s), {_f(fps, '.2f')} fps")
    for name, meta in contents.metadata.items():
        import textwrap

        # Wrapped: one 200-character line reads badly in a terminal.
        lines.extend(textwrap.wrap(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in sorted(meta.items())),
                                   width=110, subsequent_indent="    ", break_on_hyphens=False, break_long_words=False))
    if contents.attachments:
        lines.append("attachments: " + ", ".join(sorted(contents.attachments)))
    lines.extend(_topic_lines(contents.topics))
    lines.append("")
    st = Counter(p.status)
    lines.append("status:  " + "  ".join(f"{s} {st.get(s, 0)} ({100.0 * st.get(s, 0) / F:.1f}%)"
                                         for s in ("ok", "partial", "failed")))
    po = Counter(p.posture)
    lines.append("posture: " + "  ".join(f"{s} {po.get(s, 0)}" for s in POSTURES) + f"  none {po.get(None, 0)}")
    lines.append("")
    det = p.determined
    rows = []
    for j, name in enumerate(JOINTS):
        why = Counter(r for r in p.reasons[:, j] if r)
        top = why.most_common(1)[0] if why else None
        rows.append([name, f"{100.0 * det[:, j].mean():.1f}%", int((~det[:, j]).sum()), int(p.filled[:, j].sum()),
                     "" if top is None else f"{_clip(top[0])} ({top[1]})"])
    lines.append("per joint (filled = interpolated by the temporal pass, not solved in that frame):")
    lines.append(table(["joint", "coverage", "null", "filled", "most common reason"], rows))
    m = contents.metrics
    if m.values:
        timing = {k: v for k, v in m.values.items() if _is_timing(k)}
        other = {k: v for k, v in m.values.items() if k not in timing and not k.startswith(("hull.", "views."))}
        lines.extend(_views_lines(m))
        if other:
            folded, rest = _fold_by_name(other)
            lines.append("")
            lines.append(f"metrics (median over {m.frames.size} messages):")
            if rest:
                lines.append(table(["name", "median", "p95"],
                                   [[k, _f(_median(v), ".4g"), _f(_pct(v, 95), ".4g")] for k, v in rest.items()]))
            for members, rows in folded.items():
                lines.append("")
                lines.append(table(["median per " + _MEMBER_KIND[members], *(_short_name(n) for n in members)],
                                   [[fam, *(_f(_median(v), ".3g") if v is not None else "" for v in vals)]
                                    for fam, vals in rows.items()]))
        if timing:
            lines.append("")
            lines.append("timings per frame:")
            rows = []
            for k, v in timing.items():
                scale = 1.0 if k.lower().endswith("_ms") or ".ms" in k.lower() else 1000.0
                rows.append([k, f"{_median(v) * scale:.2f} ms", f"{_pct(v, 95) * scale:.2f} ms"])
            lines.append(table(["stage", "median", "p95"], rows))
    h = contents.hull
    if h is not None:
        lines.append("")
        nf = int(h.flagged.sum())
        lines.append(f"hull check: {h.frames.size} frames, {nf} flagged; median axis-inside "
                     f"{_f(100 * _median(h.axis_inside), '.1f')}%, hull-near-axis {_f(100 * _median(h.hull_near), '.1f')}%")
        if nf:
            rows = [[int(fr), _f(100 * a, ".1f") + "%", _f(100 * b, ".1f") + "%", _clip(r, 90)]
                    for fr, a, b, fl, r in zip(h.frames, h.axis_inside, h.hull_near, h.flagged, h.reasons) if fl]
            lines.append(table(["frame", "axis inside", "hull near", "reason"], rows[:20]))
            if len(rows) > 20:
                lines.append(f"  ... and {len(rows) - 20} more")
    for w in contents.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def _member_sets():
    from solver.names import LIMBS, POINTS, SEGMENTS

    return {tuple(SEGMENTS): "segment", tuple(POINTS): "point", tuple(LIMBS): "limb"}


_MEMBER_KIND: dict = {}


def _short_name(name: str) -> str:
    """``left_lower_arm`` -> ``L.forearm``: column headers of the folded metric tables."""
    side, _, rest = name.partition("_")
    if side not in ("left", "right"):
        return name
    rest = {"lower_arm": "forearm", "upper_arm": "upperarm", "lower_leg": "shank", "upper_leg": "thigh"}.get(rest, rest)
    return f"{side[0].upper()}.{rest}"


def _fold_by_name(series: dict) -> tuple[dict, dict]:
    """Split metric series into those named per segment / point / limb and the rest.

    ``solver.segment_views.left_lower_arm`` ... ``.right_upper_leg`` become one row
    ``segment_views`` of a table whose columns are the 8 segments; ``solver.limb_joint_sigma_m.left_arm.end``
    becomes row ``limb_joint_sigma_m.end`` of the limbs' table. Eight rows of one figure read
    better side by side than one under the other (the summary had ~100 such lines).

    Returns
    -------
    folded : {members (tuple of str): {row name: [series or None per member]}}
    rest : {name: series} of everything else, in the given order.
    """
    sets = _member_sets()
    _MEMBER_KIND.update(sets)
    member_of = {n: ms for ms in sets for n in ms}
    groups: dict = {}
    rest = {}
    for k, v in series.items():
        parts = k.split(".")
        if parts[0] == "solver":
            parts = parts[1:]
        hit = None
        if parts and parts[-1] in member_of and len(parts) >= 2:
            hit = (member_of[parts[-1]], ".".join(parts[:-1]), parts[-1])
        elif len(parts) >= 3 and parts[-2] in member_of:
            hit = (member_of[parts[-2]], ".".join(parts[:-2] + parts[-1:]), parts[-2])
        if hit is None:
            rest[k] = v
            continue
        members, row, member = hit
        groups.setdefault(members, {}).setdefault(row, {})[member] = v
    folded = {}
    for members, rows in groups.items():
        good = {r: [d.get(n) for n in members] for r, d in rows.items() if len(d) >= 2}
        for r, d in rows.items():
            if len(d) < 2:  # a lone member is no table row
                for n, v in d.items():
                    rest[f"{r}.{n}"] = v
        if good:
            folded[members] = good
    return folded, rest


def _view_cameras(m) -> list[str]:
    """Cameras with per-view figures in ``/metrics`` (``views.<camera>.<figure>``), in log order."""
    cams: dict[str, None] = {}
    for n in (*m.values, *m.texts):
        parts = n.split(".")
        if len(parts) == 3 and parts[0] == "views":
            cams.setdefault(parts[1], None)
    return list(cams)


def _views_lines(m) -> list[str]:
    """Per camera: median silhouette area and quality, frames with a reason and the most common one."""
    cams = _view_cameras(m)
    if not cams:
        return []
    rows = []
    for c in cams:
        # Reasons that differ only in their figures ("only 20 px", "only 8 px") count as one.
        why = Counter(re.sub(r"\d+(\.\d+)?", "N", r) for r in m.texts.get(f"views.{c}.reason", ()) if r)
        top = why.most_common(1)[0] if why else None
        rows.append([c, _f(_median(m.values.get(f"views.{c}.area_px", np.array([]))), ".0f"),
                     _f(_median(m.values.get(f"views.{c}.quality", np.array([]))), ".2f"), sum(why.values()),
                     "" if top is None else f"{_clip(top[0])} ({top[1]})"])
    return ["", "views (median over frames):",
            table(["camera", "area px", "quality", "frames with a reason", "most common reason"], rows)]


def _pct(v: np.ndarray, q: float) -> float:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else math.nan


def _topic_lines(topics) -> list[str]:
    """Topics with message counts; per-camera topics (``/<camera>/<kind>``) folded into one line."""
    per_cam: dict[str, dict[str, int]] = {}
    other = []
    for t, n in sorted(topics.items()):
        parts = t.split("/")
        if len(parts) == 3 and parts[2] in ("image", "mask", "annotations", "calibration"):
            per_cam.setdefault(parts[2], {})[parts[1]] = n
        else:
            other.append(f"{t} ({n})")
    lines = ["topics: " + ", ".join(other)]
    cams = sorted({c for d in per_cam.values() for c in d})
    if cams:
        kinds = ", ".join(f"{k} {'/'.join(str(per_cam[k].get(c, 0)) for c in cams)}" for k in sorted(per_cam))
        lines.append(f"camera topics /<camera>/... ({', '.join(cams)}): {kinds}")
    return lines


def frame_text(contents, frame: int) -> str:
    """One frame: every joint's coordinates or reason, posture, status, that frame's metrics."""
    from solver.errors import InputError
    from solver.names import JOINTS

    p = contents.poses
    try:
        i = p.index_of(frame)
    except KeyError:
        raise InputError(str(contents.path), f"frame {frame} is not in the log",
                         f"choose a frame between {int(p.frames.min())} and {int(p.frames.max())}") from None
    lines = [f"frame {frame}  time {p.times_s[i]:.3f} s  status {p.status[i]}  posture {p.posture[i] or 'none'}"]
    rows = []
    for j, name in enumerate(JOINTS):
        x = p.joints_m[i, j]
        if np.all(np.isfinite(x)):
            rows.append([name, f"{x[0]:.4f}", f"{x[1]:.4f}", f"{x[2]:.4f}", ""])
        else:
            rows.append([name, "-", "-", "-", p.reasons[i, j]])
    lines.append(table(["joint", "x [m]", "y [m]", "z [m]", "reason"], rows))
    m = contents.metrics
    hits = np.flatnonzero(m.frames == int(frame))
    if hits.size:
        k = int(hits[0])
        cams = _view_cameras(m)
        if cams:
            # Why a view gave little (an empty frame, the subject at the border): the first thing to look at.
            lines.append("views:")
            lines.append(table(["camera", "area px", "quality", "reason"],
                               [[c, _f(float(m.values.get(f"views.{c}.area_px", [math.nan] * (k + 1))[k]), ".0f"),
                                 _f(float(m.values.get(f"views.{c}.quality", [math.nan] * (k + 1))[k]), ".2f"),
                                 str(m.texts.get(f"views.{c}.reason", [""] * (k + 1))[k])] for c in cams]))
        why = m.texts.get("labelling.reasons")
        if why is not None and why[k]:
            lines.append(f"labelling: {why[k]}")
        lines.append("diagnostics:")
        lines.append(table(["name", "value"], [[n, _f(float(v[k]), ".6g")] for n, v in m.values.items()
                                               if math.isfinite(float(v[k])) and not n.startswith("views.")]))
    h = contents.hull
    if h is not None:
        hh = np.flatnonzero(h.frames == int(frame))
        if hh.size:
            k = int(hh[0])
            lines.append(f"hull check: axis inside {_f(100 * h.axis_inside[k], '.1f')}%, hull near axis "
                         f"{_f(100 * h.hull_near[k], '.1f')}%" + (f", FLAGGED: {h.reasons[k]}" if h.flagged[k] else ", ok"))
    return "\n".join(lines)


# -- truth ------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TruthComparison:
    """Errors of a log's joints against a rendered session's truth, per joint.

    Attributes
    ----------
    frames : (F,) int64
        Frames in both the log and the truth.
    error_m : (F, 15) float64
        Euclidean error, metres; NaN where the log has null.
    coverage : (15,) float64
        Share of those frames where the joint is determined, in [0, 1].
    swaps : (4,) int64
        Per limb (:data:`solver.names.LIMBS`) pair, frames where the log's left and right limbs
        are closer to the truth's opposite side than to their own (left/right swapped).
    swapped : (F, 2) bool
        Per frame, the arms (column 0) and the legs (column 1) swapped by that rule.
    posture_agree : float
        Share of frames whose posture matches the truth's (NaN when the truth has none).
    filled : (F, 15) bool
        Joints the temporal pass interpolated (:attr:`pipeline.logread.PoseTrack.filled`): they count
        as determined, and their errors are also reported on their own.
    """

    frames: np.ndarray
    error_m: np.ndarray
    coverage: np.ndarray
    swaps: np.ndarray
    posture_agree: float
    swapped: np.ndarray
    filled: np.ndarray


def truth_path(session: Path) -> Path:
    """``SESSION/truth/joints.json``, or ``session`` itself when it is a JSON file."""
    session = Path(session)
    return session if session.suffix.lower() == ".json" or session.is_file() else session / "truth" / "joints.json"


def read_truth(session: Path):
    """(frames (T,) int64, joints (T, 15, 3) float64, posture (T,) object) of ``truth/joints.json``.

    ``session`` may also be a JSON file of that layout, e.g. another log's ``silmocap export
    --format json`` (null joints become NaN), to compare two runs.
    """
    import json

    from solver.errors import InputError
    from solver.names import JOINTS

    path = truth_path(session)
    if not path.is_file():
        raise InputError(str(path), "not found", "--truth takes a session rendered by 'silmocap render' (with truth/) "
                                                 "or a joints JSON file")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        frames = np.array([int(f["frame"]) for f in doc["frames"]], np.int64)
        joints = np.full((frames.size, len(JOINTS), 3), np.nan)
        posture = np.empty(frames.size, object)
        for i, f in enumerate(doc["frames"]):
            for j, n in enumerate(JOINTS):
                v = f["joints"].get(n)
                if v is not None:
                    joints[i, j] = v
            posture[i] = f.get("posture")
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        problem = "is not JSON text" if isinstance(exc, UnicodeDecodeError) else f"is not a truth file ({type(exc).__name__}: {exc})"
        raise InputError(str(path), problem, "give a session rendered by 'silmocap render', or a JSON of truth/joints.json's "
                                             "layout (e.g. 'silmocap export --format json')") from None
    return frames, joints, posture


def compare_with_truth(poses, t_frames: np.ndarray, t_joints: np.ndarray, t_posture: np.ndarray) -> TruthComparison:
    """Per-joint errors of ``poses`` (a :class:`pipeline.logread.PoseTrack`) against the truth."""
    from solver.names import JOINT_INDEX, LIMB_JOINTS, LIMBS

    common, li, ti = np.intersect1d(poses.frames, t_frames, return_indices=True)
    est = poses.joints_m[li]
    tru = t_joints[ti]
    err = np.linalg.norm(est - tru, axis=-1)
    cov = np.isfinite(err).mean(axis=0) if common.size else np.zeros(est.shape[1])
    swaps = np.zeros(len(LIMBS), np.int64)
    swapped = np.zeros((common.size, len(LIMBS) // 2), bool)
    # A limb pair is swapped when matching left<->right lowers the summed error of its end and middle
    # joints by more than half (a clear swap, not noise around the middle). Joints the log leaves
    # undetermined drop out of both sums alike, so a swap with an elbow missing still counts.
    for k in range(0, len(LIMBS), 2):
        a = [JOINT_INDEX[n] for n in LIMB_JOINTS[LIMBS[k]][:2]]
        b = [JOINT_INDEX[n] for n in LIMB_JOINTS[LIMBS[k + 1]][:2]]
        direct = np.concatenate([np.linalg.norm(est[:, a] - tru[:, a], axis=-1),
                                 np.linalg.norm(est[:, b] - tru[:, b], axis=-1)], axis=1)
        crossed = np.concatenate([np.linalg.norm(est[:, a] - tru[:, b], axis=-1),
                                  np.linalg.norm(est[:, b] - tru[:, a], axis=-1)], axis=1)
        seen = np.isfinite(direct) & np.isfinite(crossed)
        d = np.where(seen, direct, 0.0).sum(-1)
        c = np.where(seen, crossed, 0.0).sum(-1)
        swapped[:, k // 2] = seen.any(-1) & (c < 0.5 * d)
        swaps[k] = swaps[k + 1] = int(np.sum(swapped[:, k // 2]))
    tp = t_posture[ti]
    has = np.array([x is not None for x in tp], bool)
    agree = float(np.mean(poses.posture[li][has] == tp[has])) if has.any() else math.nan
    return TruthComparison(common, err, cov, swaps, agree, swapped, np.asarray(poses.filled, bool)[li])


def truth_text(cmp: TruthComparison, session: Path) -> str:
    from solver.names import JOINTS, LIMBS

    n = cmp.frames.size
    lines = [f"truth: {truth_path(session)}: {n} frames in common"]
    if n == 0:
        return "\n".join(lines + ["  no frame of the log is in the truth: is it the right session?"])
    rows = []
    for j, name in enumerate(JOINTS):
        e = cmp.error_m[:, j]
        e = e[np.isfinite(e)] * 1000.0
        stats = [np.mean(e), np.median(e), np.percentile(e, 95), np.max(e)] if e.size else [math.nan] * 4
        rows.append([name] + [_f(float(s), ".1f") for s in stats] + [f"{100 * cmp.coverage[j]:.1f}%"])
    allv = cmp.error_m[np.isfinite(cmp.error_m)] * 1000.0
    if allv.size:
        rows.append(["ALL", _f(float(allv.mean()), ".1f"), _f(float(np.median(allv)), ".1f"),
                     _f(float(np.percentile(allv, 95)), ".1f"), _f(float(allv.max()), ".1f"),
                     f"{100 * np.isfinite(cmp.error_m).mean():.1f}%"])
    lines.append(table(["joint", "mean mm", "median mm", "p95 mm", "max mm", "coverage"], rows))
    fe = cmp.error_m[cmp.filled & np.isfinite(cmp.error_m)] * 1000.0
    if fe.size:
        lines.append(f"filled by the temporal pass: {fe.size} joints ({100 * fe.size / cmp.error_m.size:.1f}% of "
                     f"frames x joints), their error mean {fe.mean():.1f} mm, p95 {np.percentile(fe, 95):.1f} mm")
    lines.append("left/right swaps (frames): " + ", ".join(
        f"{LIMBS[k].split('_')[1]}s {int(cmp.swaps[k])}" for k in range(0, len(LIMBS), 2)))
    if math.isfinite(cmp.posture_agree):
        lines.append(f"posture agrees with truth: {100 * cmp.posture_agree:.1f}% of frames")
    else:
        lines.append("posture agrees with truth: not compared (the truth gives no posture)")
    return "\n".join(lines)


# -- main -------------------------------------------------------------------------------------------
def main(args: argparse.Namespace) -> int:
    from pipeline.logread import read_log
    from pipeline.process import print_lines as print  # noqa: A001 - `review LOG | head` is no error
    from solver.errors import InputError

    if args.overlay is not None and (args.frame is None or args.output is None):
        raise InputError(str(args.log), "--overlay needs --frame N and -o FILE.png",
                         f"e.g. silmocap review {args.log} --overlay {args.overlay} --frame 0 -o overlay.png")
    if args.output is not None and args.overlay is None:
        raise InputError(str(args.output), "-o is the --overlay's file", "add --overlay CAMERA --frame N, or use --plot FILE.png")
    from pipeline.export import check_writable

    for out in (args.plot, args.output):
        if out is not None:
            check_writable(out, force=args.force)
    contents = read_log(args.log)
    for w in contents.warnings:
        sys.stderr.write(f"silmocap review: warning: {w}\n")
    shown = False
    if args.frame is not None and args.overlay is None:
        print(frame_text(contents, args.frame))
        shown = True
    if args.truth is not None:
        t = read_truth(args.truth)
        print(truth_text(compare_with_truth(contents.poses, *t), args.truth))
        shown = True
    if args.plot is not None:
        from pipeline.plots import plot_log

        plot_log(contents, args.plot, force=args.force)
        if not getattr(args, "quiet", False):
            print(f"silmocap review: plot -> {args.plot}")
        shown = True
    if args.overlay is not None:
        from pipeline.plots import overlay_frame

        src = overlay_frame(contents, args.overlay, args.frame, args.output, session=args.session, force=args.force)
        if not getattr(args, "quiet", False):
            print(f"silmocap review: overlay of {args.overlay} frame {args.frame} ({src}) -> {args.output}")
        shown = True
    if not shown:
        print(summary_text(contents))
    return 0
