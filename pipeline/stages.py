"""Scheduling the per-view stages (decode, segmentation, centre-line extraction) over frames and cameras.

The per-view work is independent across cameras, so the cameras are split into ``workers``
groups; each group is one :class:`ViewWorker`, running in its own process
(``ProcessPoolExecutor(max_workers=1)`` per group, so a camera's stateful background model
always lives in the same process) or, with one worker, in the main process. A worker decodes
its own cameras (threads, :func:`pipeline.video.read_in_step`), segments each image, extracts the
view's features (:func:`centerline.extract_view`) and encodes what the log needs (mask PNG,
optional JPEG), so only small results cross process boundaries. :func:`iter_views` yields
frames strictly in order with a bounded number of blocks in flight: memory is constant in the
video's length. The stateful cross-view labelling and the solver stay in the main process.

Worker processes are forked (Linux) from the main process once it has imported everything and
run the centre-line code once (:func:`warm_up`: any JIT compilation or lazy import happens there),
so the workers inherit it all instead of paying it again (a spawned worker re-imports numpy /
OpenCV / scikit-image / the project: ~0.5-1 s of CPU each, and ~3 s more while the centre lines
used skan's numba code). Forking is made safe by (a) OpenCV's thread pool being shut down in the
main process first (``cv2.setNumThreads(1)``: a child forked while the parent's pool exists
deadlocks in it, measured), (b) every worker forked before any thread of the pools starts, and
(c) forking only a process without other Python threads (else the workers are spawned).
``SILMOCAP_WORKER_START=spawn`` spawns them always.
"""
from __future__ import annotations

import atexit
import contextlib
import logging
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Iterator, Sequence

import numpy as np

from solver.errors import InputError, SilmocapError

from .session import Session

log = logging.getLogger(__name__)

STALL_TIMEOUT_ENV = "SILMOCAP_STALL_TIMEOUT_S"
"""Seconds a worker may produce nothing before the run fails (default :data:`STALL_TIMEOUT_S`)."""
STALL_TIMEOUT_S = 120.0
TEST_STALL_ENV = "SILMOCAP_TEST_WORKER_STALL_AT"
"""Test hook: a worker process sleeps (as if stuck) when asked for a block starting at or after this frame."""
START_METHOD_ENV = "SILMOCAP_WORKER_START"
"""How worker processes start: ``fork`` (default on Linux) or ``spawn`` (default elsewhere)."""


def start_method() -> str:
    """The worker processes' start method: :data:`START_METHOD_ENV` if valid, else ``fork`` on Linux.

    Elsewhere ``spawn``: macOS has ``fork`` but its system libraries are not fork-safe once used
    (Python itself defaults to ``spawn`` there), and Windows has no ``fork``.
    """
    available = mp.get_all_start_methods()
    wanted = os.environ.get(START_METHOD_ENV, "").strip().lower()
    if wanted in ("fork", "spawn") and wanted in available:
        return wanted
    return "fork" if sys.platform.startswith("linux") and "fork" in available else "spawn"


def stall_timeout_s() -> float:
    """The stall guard's timeout: :data:`STALL_TIMEOUT_ENV` if set, else :data:`STALL_TIMEOUT_S` seconds."""
    try:
        value = float(os.environ.get(STALL_TIMEOUT_ENV, STALL_TIMEOUT_S))
    except ValueError:
        value = STALL_TIMEOUT_S
    return value if value > 0 else STALL_TIMEOUT_S


@dataclass(frozen=True)
class ViewSettings:
    """What every worker needs to know (picklable).

    Attributes
    ----------
    background : str
        ``plate``, ``median``, ``mog2`` or ``knn``.
    images : bool
        Also return each image as JPEG (for ``/<camera>/image``).
    masks : bool
        Return the mask bits (for the hull check).
    extract : bool
        Run the centre-line extraction (False: segmentation only).
    segmentation_config, centerline_config : frozen configs or None (the defaults)
    outside_block : int
        Block size (pixels) of the outside-distance map each view returns (:func:`outside_map`);
        0 = no map.
    """

    background: str
    images: bool = False
    masks: bool = False
    extract: bool = True
    segmentation_config: Any = None
    centerline_config: Any = None
    outside_block: int = 0


def outside_map(mask: np.ndarray, block: int, *, bbox: "tuple[int, int, int, int] | None" = None) -> "Any | None":
    """The silhouette's coarse outside-distance map (:class:`solver.silhouette.OutsideMap`).

    The mask is max-pooled over ``block`` x ``block`` pixels (a block is silhouette if any pixel
    is), then OpenCV's Euclidean distance transform of the complement, in full-resolution
    pixels (x ``block``), rounded down and saturated to uint8. The distance transform is deferred
    (:meth:`solver.silhouette.OutsideMap.deferred` with :func:`pooled_distance`): it costs ~0.45 ms
    for 640x480 at block 2 (one core), the pooling ~0.1 ms; most maps never need it.

    Parameters
    ----------
    mask : (H, W) bool
    block : int
        Pooling factor, >= 1.
    bbox : (x0, y0, x1, y1) int, optional
        The mask's end-exclusive bounding box (:attr:`segmentation.Silhouette.bbox`), if known
        (else computed): only the blocks over it are pooled.

    Returns
    -------
    OutsideMap or None
        None for an empty mask (no evidence).
    """
    import cv2

    from solver.silhouette import OutsideMap

    if bbox is None:
        from segmentation.silhouette import mask_bbox

        bbox = mask_bbox(mask)
    x0, y0, x1, y1 = (int(v) for v in bbox)
    if x1 <= x0 or y1 <= y0:
        return None
    H, W = mask.shape
    h, w = -(-H // block), -(-W // block)
    # Only the blocks over the box are pooled (a block's value depends on its own pixels only; the
    # others hold no silhouette), the region padded with zeros to whole blocks. A box average of
    # 0 / 255 is > 0 wherever the block holds any silhouette pixel (255 / block^2 >= 1 for blocks up
    # to 15): a max-pool at OpenCV's speed.
    bx0, by0, bx1, by1 = x0 // block, y0 // block, -(-x1 // block), -(-y1 // block)
    region = np.zeros(((by1 - by0) * block, (bx1 - bx0) * block), np.uint8)
    sy1, sx1 = min(by1 * block, H), min(bx1 * block, W)
    region[:sy1 - by0 * block, :sx1 - bx0 * block] = mask[by0 * block:sy1, bx0 * block:sx1].view(np.uint8)
    pooled = np.zeros((h, w), bool)
    pooled[by0:by1, bx0:bx1] = cv2.resize(region * np.uint8(255), (bx1 - bx0, by1 - by0),
                                          interpolation=cv2.INTER_AREA) > 0
    # The distance transform (~0.45 ms, most of this function) only where the silhouette check
    # asks for a distance outside the silhouette: in the main process, on demand (most views' limbs
    # project inside: their maps never need it).
    return OutsideMap.deferred(pooled, int(block), pooled_distance)


def pooled_distance(pooled: np.ndarray, block: int) -> np.ndarray:
    """(h, w) uint8: distance (full-resolution pixels, rounded down, saturated at 255) of every block
    of a pooled silhouette ``pooled`` (h, w) bool to the nearest silhouette block (:func:`outside_map`)."""
    import cv2

    # 5x5 mask: within ~2 % of the exact Euclidean distance, at 3/4 of DIST_MASK_PRECISE's time.
    d = cv2.distanceTransform((~np.ascontiguousarray(pooled, bool)).view(np.uint8), cv2.DIST_L2, 5)
    return np.minimum(d * block, 255.0).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class ViewResult:
    """One camera's output for one frame.

    Attributes
    ----------
    camera : str
    features : ViewFeatures or None
        None when the silhouette is empty or the extraction found nothing.
    area_px : int
    quality : float
        The silhouette's quality in [0, 1].
    reason : str
        Why the quality is low / the view is missing.
    mask_png : bytes
        The silhouette, PNG 0 / 255.
    mask_bits : (H, ceil(W / 8)) uint8 or None
        ``np.packbits`` of the mask rows (only when :attr:`ViewSettings.masks`).
    jpeg : bytes or None
        The image (only when :attr:`ViewSettings.images`).
    timings_s : dict of str to float
        ``decode``, ``segmentation``, ``centerline``, ``encode`` seconds (wall).
    cpu_s : dict of str to float
        ``segmentation``, ``centerline``, ``encode``: CPU seconds of the worker's thread
        (``time.thread_time``; OpenCV runs one thread per worker, in that thread). On shared
        cores the wall times include waiting for a core; these do not.
    outside : solver.silhouette.OutsideMap or None
        The silhouette's coarse outside-distance map (:func:`outside_map`, for the solver's
        silhouette check); None when the silhouette is empty or the map was not asked for
        (:attr:`ViewSettings.outside_block` 0). Made in the ``encode`` step.
    """

    camera: str
    features: Any
    area_px: int
    quality: float
    reason: str
    mask_png: bytes
    mask_bits: "np.ndarray | None"
    jpeg: "bytes | None"
    timings_s: dict
    cpu_s: dict = field(default_factory=dict)
    outside: Any = None

    def mask(self, width: int) -> np.ndarray:
        """The mask (H, W) bool from :attr:`mask_bits`."""
        if self.mask_bits is None:
            raise ValueError("masks were not requested")
        return np.unpackbits(self.mask_bits, axis=1, count=width).astype(bool)


class _WorkerError(Exception):
    """A worker's failure, made picklable (InputError's constructor takes three arguments)."""

    def __init__(self, kind: str, source: str, problem: str, fix: str) -> None:
        super().__init__(kind, source, problem, fix)
        self.kind, self.source, self.problem, self.fix = kind, source, problem, fix

    def reraise(self) -> None:
        if self.kind == "input":
            raise InputError(self.source, self.problem, self.fix)
        raise SilmocapError(self.problem)


class ViewWorker:
    """Decode, segment and extract the views of some cameras over a frame range, in order.

    Parameters
    ----------
    session : Session
    cameras : sequence of str
        This worker's cameras.
    frames : range
        Frames to process, in order; :meth:`next_block` walks through them.
    settings : ViewSettings
    threads : bool
        Decode each camera in a thread.
    """

    def __init__(self, session: Session, cameras: Sequence[str], frames: range, settings: ViewSettings, *,
                 threads: bool = True) -> None:
        from segmentation import SegmentationConfig

        from .video import read_in_step

        self.session = session
        self.cameras = list(cameras)
        self.settings = settings
        self.seg_config = settings.segmentation_config or SegmentationConfig()
        if settings.extract:
            from centerline import CenterlineConfig

            self.cl_config = settings.centerline_config or CenterlineConfig()
        self.models = [self._model(c, frames) for c in self.cameras]
        self._frames = read_in_step(session, frames, self.cameras, threads=threads)
        self._error: InputError | None = None
        self.next_frame = frames.start
        """The first frame of the next block."""

    def close(self) -> None:
        """Stop and join the decoding threads (idempotent)."""
        self._frames.close()

    def _model(self, camera: str, frames: range):
        import cv2
        from segmentation import make_background_model

        from .video import read_frames

        kind = self.settings.background
        plate = None
        if camera in self.session.backgrounds and kind in ("plate", "mog2", "knn"):
            plate = cv2.imread(str(self.session.backgrounds[camera]), cv2.IMREAD_COLOR)
        sample = None
        if kind == "median":
            # Spread over the whole session, not only the frames processed: the more the subject
            # moves between the samples, the cleaner the median (segmentation's requirement).
            total = self.session.n_frames
            n = min(total, int(getattr(self.seg_config, "median_max_frames", 31)))
            idx = np.unique(np.linspace(0, total - 1, n).round().astype(int))
            sample = read_frames(self.session.source(camera), idx.tolist())
        try:
            return make_background_model(kind, plate=plate, frames=sample, config=self.seg_config)
        except ValueError as exc:
            raise InputError(str(self.session.root), f"camera {camera!r}: {exc}",
                             "add background/<camera>.png or choose --background median") from None

    def next_block(self, n: int) -> list[tuple[int, list[ViewResult]]]:
        """The next ``n`` frames (fewer at the end): ``[(frame, [ViewResult per camera])]``."""
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            try:
                frame, images = next(self._frames)
            except StopIteration:
                break
            except InputError as exc:
                if not out:
                    raise
                # The frames before the damaged one are returned first; the error comes next call.
                self._error = exc
                break
            decode_s = (time.perf_counter() - t0) / max(1, len(images))
            self.next_frame = frame + 1
            out.append((frame, [self._view(c, m, img, decode_s) for c, m, img in zip(self.cameras, self.models, images)]))
        return out

    def _view(self, camera: str, model, image: np.ndarray, decode_s: float) -> ViewResult:
        from .log import encode_jpeg, encode_mask

        t0, c0 = time.perf_counter(), time.thread_time()
        sil = model.segment(image)
        t1, c1 = time.perf_counter(), time.thread_time()
        features = None
        reason = sil.reason
        if self.settings.extract and not sil.empty:
            from centerline import extract_view

            try:
                features = extract_view(sil.mask, self.session.rig[camera], self.session.body, config=self.cl_config)
            except Exception as exc:  # noqa: BLE001 - one odd silhouette must not stop a long run
                # A bug of the extraction, not of the user's input: the view is dropped with its
                # reason (in /metrics) and the traceback goes to the debug log.
                log.warning("camera %s: centre-line extraction failed (%s: %s); view dropped", camera,
                            type(exc).__name__, exc)
                log.debug("extraction traceback", exc_info=True)
                reason = f"centre-line extraction failed: {type(exc).__name__}: {exc}"
        elif sil.empty:
            reason = reason or "empty silhouette"
        t2, c2 = time.perf_counter(), time.thread_time()
        png = encode_mask(sil.mask)
        bits = np.packbits(sil.mask, axis=1) if self.settings.masks else None
        jpeg = encode_jpeg(image) if self.settings.images else None
        outside = outside_map(sil.mask, self.settings.outside_block, bbox=sil.bbox) \
            if self.settings.outside_block > 0 and not sil.empty else None
        t3, c3 = time.perf_counter(), time.thread_time()
        return ViewResult(camera, features, int(sil.area_px), float(sil.quality), reason, png, bits, jpeg,
                          {"decode": decode_s, "segmentation": t1 - t0, "centerline": t2 - t1, "encode": t3 - t2},
                          {"segmentation": c1 - c0, "centerline": c2 - c1, "encode": c3 - c2}, outside)


# -- process workers ----------------------------------------------------------------------------------
_WORKER: ViewWorker | None = None


def _init_worker(session: Session, cameras: list[str], frames: range, settings: ViewSettings) -> None:
    # Ctrl-C is the main process's to handle: it finishes the log and stops the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A forked worker inherits the main process's SIGTERM handler (SIGTERM as Ctrl-C): a worker
    # told to stop stops.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # SIGUSR1 prints every thread's Python stack on stderr: what the stall guard asks a stuck
    # worker for (with -vv) before stopping it, so a hang leaves a trace to act on.
    import faulthandler

    faulthandler.register(signal.SIGUSR1, all_threads=True)
    import cv2

    # One OpenCV thread per worker process: the workers already share the cores.
    cv2.setNumThreads(1)
    global _WORKER
    try:
        _WORKER = ViewWorker(session, cameras, frames, settings)
        # A spawned worker ends with a full interpreter shutdown (not os._exit as a forked one):
        # its decoding threads are stopped and joined first, so none is inside OpenCV / FFmpeg
        # (holding their locks) while the interpreter and the libraries' destructors tear down.
        atexit.register(_close_worker)
        if settings.extract and not _WARM:
            # The JIT compilation of the skeleton code (skan's numba jitclass, not cacheable on
            # disk) happens here, not on the first frame (a forked worker inherits it compiled).
            warm_up(session)
    except InputError as exc:
        _WORKER = _WorkerError("input", exc.source, exc.problem, exc.fix)  # type: ignore[assignment]
    except Exception as exc:  # noqa: BLE001 - reported by the main process in one line, not as a dead pool
        log.exception("worker start-up failed")
        _WORKER = _WorkerError("other", "", f"a worker failed to start: {type(exc).__name__}: {exc}", "")  # type: ignore[assignment]


def _close_worker() -> None:
    if isinstance(_WORKER, ViewWorker):
        _WORKER.close()


def _run_block(n: int) -> "list[tuple[int, list[ViewResult]]] | _WorkerError":
    if isinstance(_WORKER, _WorkerError):
        return _WORKER
    stall_at = os.environ.get(TEST_STALL_ENV)
    if stall_at and _WORKER is not None and _WORKER.next_frame >= int(stall_at):
        time.sleep(3600)  # the test hook: a worker stuck for good
    try:
        return _WORKER.next_block(n)  # type: ignore[union-attr]
    except InputError as exc:
        return _WorkerError("input", exc.source, exc.problem, exc.fix)
    except Exception as exc:  # noqa: BLE001 - reported in one line by the main process
        log.exception("worker failed")
        return _WorkerError("other", "", f"a worker failed: {type(exc).__name__}: {exc}", "")


_WARM = False
"""True once :func:`warm_up` has run in this process (inherited by forked workers)."""


def warm_up(session: Session) -> None:
    """Run the centre-line extraction once on a drawn stick figure, so its JIT compilation happens here."""
    import cv2

    global _WARM
    try:
        from centerline import extract_view

        cam = session.rig.cameras[0]
        w, h = cam.size
        mask = np.zeros((h, w), np.uint8)
        cx, s = w // 2, h / 10.0
        pts = {"head": (cx, 1.2 * s), "neck": (cx, 2.5 * s), "hip": (cx, 5.0 * s), "lh": (cx - 2 * s, 4.5 * s),
               "rh": (cx + 2 * s, 4.5 * s), "lf": (cx - 1.2 * s, 9 * s), "rf": (cx + 1.2 * s, 9 * s)}
        p = {k: (int(x), int(y)) for k, (x, y) in pts.items()}
        for a, b in (("neck", "hip"), ("neck", "lh"), ("neck", "rh"), ("hip", "lf"), ("hip", "rf")):
            cv2.line(mask, p[a], p[b], 255, max(2, int(s * 0.4)))
        cv2.circle(mask, p["head"], max(2, int(s * 0.6)), 255, -1)
        extract_view(mask > 0, cam, session.body)
        _WARM = True
    except Exception as exc:  # noqa: BLE001 - only a speed-up; the real frames report real problems
        log.debug("warm-up of the centre-line extraction failed: %s", exc)


def split_cameras(cameras: Sequence[str], workers: int) -> list[list[str]]:
    """Cameras dealt round-robin into ``min(workers, len(cameras))`` non-empty groups."""
    k = max(1, min(int(workers), len(cameras)))
    return [list(cameras[i::k]) for i in range(k)]


def iter_views(session: Session, frames: range, settings: ViewSettings, *, workers: int = 2,
               block: int = 4, in_flight: int = 2,
               stall_timeout: "float | None" = None) -> Iterator[tuple[int, list[ViewResult]]]:
    """Every frame's per-view results, in frame order, all of the session's cameras in rig order.

    Parameters
    ----------
    workers : int
        Processes for the per-view work (1: in the main process, decoding in threads).
    block : int
        Frames per task.
    in_flight : int
        Tasks queued per worker (bounds memory).
    stall_timeout : float, optional
        Seconds a worker process may take for one block (its start-up included) before the run
        fails with :class:`SilmocapError` (default :func:`stall_timeout_s`, 120 s).
    """
    cameras = list(session.cameras)
    if workers <= 1:
        worker = ViewWorker(session, cameras, frames, settings)
        try:
            while True:
                got = worker.next_block(block)
                if not got:
                    return
                yield from got
        finally:
            worker.close()
    groups = split_cameras(cameras, workers)
    order = {c: i for i, c in enumerate(cameras)}
    stall_s = stall_timeout_s() if stall_timeout is None else float(stall_timeout)
    method = start_method()
    others = [t.name for t in threading.enumerate() if t is not threading.current_thread()]
    if method == "fork" and others:
        # A thread of this process could hold a lock the children need (and Python 3.12+ warns):
        # fork only a single-threaded process. 'run' and 'observe' have no other thread here.
        log.debug("workers spawned, not forked: other threads alive (%s)", ", ".join(others))
        method = "spawn"
    log.debug("%d worker processes started by %s", len(groups), method)
    pools: list[ProcessPoolExecutor] = []
    pending: list[list[Future]] = [[] for _ in groups]
    finished = False
    cv_threads = _prepare_fork(session, settings) if method == "fork" else None
    try:
        ctx = mp.get_context(method)
        with _one_thread_per_library():
            for g in groups:
                pools.append(ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_init_worker,
                                                 initargs=(session, g, frames, settings)))
            if method == "fork":
                # Every worker is forked now, before the first submission starts the first pool's
                # manager thread: a child forked while another thread runs may inherit a lock that
                # thread held (CPython issue 90622; ProcessPoolExecutor asserts it for one pool).
                for p in pools:
                    _launch(p)
        remaining = len(frames)
        queued = 0

        def top_up() -> None:
            nonlocal queued
            while queued < remaining and len(pending[0]) < in_flight:
                n = min(block, remaining - queued)
                for p, q in zip(pools, pending):
                    q.append(p.submit(_run_block, n))
                queued += n

        with _one_thread_per_library():
            top_up()  # the first submissions start spawned worker processes (their environment is copied then)
        while pending[0]:
            parts = []
            for k, q in enumerate(pending):
                fut = q.pop(0)
                try:
                    # A worker that produces nothing for stall_s (stuck in a lock, a decoder, the
                    # system out of memory and swapping) fails the run in one line instead of
                    # hanging it; the main process then finishes the log of the frames done.
                    res = fut.result(timeout=stall_s)
                except FutureTimeout:
                    _dump_stacks(pools[k])
                    raise SilmocapError(
                        f"worker process {k + 1} of {len(groups)} (cameras {','.join(groups[k])}) produced nothing for "
                        f"{stall_s:.0f} s and was stopped (stuck?); retry, or run with --workers 1 "
                        "(-vv prints the stuck worker's thread stacks)") from None
                except BrokenProcessPool:
                    raise SilmocapError("a worker process died (out of memory?); the log holds the frames done so far; "
                                        "retry with --workers 1 or fewer frames") from None
                if isinstance(res, _WorkerError):
                    res.reraise()
                parts.append(res)
            top_up()
            for rows in zip(*parts):
                frame = rows[0][0]
                views = [v for _, vs in rows for v in vs]
                views.sort(key=lambda v: order[v.camera])
                yield frame, views
        finished = True
    finally:
        # At the end the workers are idle and exit on their own; after an error, Ctrl-C or an
        # early close their blocks in progress are of no use: they are stopped at once, so the
        # log is finished without waiting for them.
        stop_pools(pools, grace_s=5.0 if finished else 0.0)
        if cv_threads is not None:
            import cv2

            cv2.setNumThreads(cv_threads)


def _prepare_fork(session: Session, settings: ViewSettings) -> int:
    """Make this process safe and worth forking workers from; returns OpenCV's thread count to restore.

    OpenCV's thread pool is shut down (``setNumThreads(1)`` joins its threads): a child forked
    while it exists finds its state but not its threads, and the child's own ``setNumThreads(1)``
    then waits for them for ever (measured: both children hung; with the pool shut down first,
    neither). The main process works single-threaded while the workers run anyway: they hold
    the cores. The centre-line code is JIT-compiled here once, for every worker. Buffered output
    is flushed so that no child writes it a second time.
    """
    import cv2

    previous = cv2.getNumThreads()
    cv2.setNumThreads(1)
    if settings.extract and not _WARM:
        warm_up(session)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    return previous


def _launch(pool: ProcessPoolExecutor) -> None:
    """Fork a pool's worker processes now (CPython's private methods: 3.11+ ``_launch_processes``, 3.10 ``_adjust_process_count``)."""
    launch = getattr(pool, "_launch_processes", None) or getattr(pool, "_adjust_process_count", None)
    if launch is not None:
        launch()


_LIBRARY_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_per_library() -> Iterator[None]:
    """The environment of worker processes started inside: numpy's BLAS / OpenMP single-threaded.

    Each worker is one thread of image work already (OpenCV: ``setNumThreads(1)``); a BLAS
    thread pool per worker only oversubscribes the shared cores. A variable the user has set is
    left as it is.
    """
    added = [k for k in _LIBRARY_THREADS if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _dump_stacks(pool: ProcessPoolExecutor) -> None:
    """With debug logging: ask a pool's workers to print their threads' stacks (faulthandler, SIGUSR1)."""
    if not log.isEnabledFor(logging.DEBUG):
        return
    for proc in list(getattr(pool, "_processes", {}).values()):
        try:
            os.kill(proc.pid, signal.SIGUSR1)
        except OSError:
            pass
    time.sleep(0.5)


def stop_pools(pools: Sequence[ProcessPoolExecutor], *, grace_s: float = 5.0) -> None:
    """Stop worker processes: queued blocks cancelled, a worker still busy after ``grace_s`` killed (0: at once).

    ``shutdown(wait=False)`` alone would leave a stuck worker behind, and the interpreter's exit
    handler (which joins every pool's manager thread, which waits for its workers) would then
    hang the exit of the main process too. So every worker is joined with a deadline and
    killed past it (its state is of no further use: the run is over); the manager thread then
    sees the worker gone and ends.
    """
    # CPython's attributes (3.8-3.13). shutdown(wait=False) sets both to None, so keep the objects:
    # the manager thread keeps adding to the same dict if it starts a process after this point.
    tables = [getattr(p, "_processes", None) or {} for p in pools]
    threads = [getattr(p, "_executor_manager_thread", None) for p in pools]
    for p in pools:
        p.shutdown(wait=False, cancel_futures=True)
    deadline = time.monotonic() + grace_s

    def reap(procs: list) -> None:
        for proc in procs:
            proc.join(timeout=max(0.0, deadline - time.monotonic()))
        for proc in procs:
            if proc.is_alive():
                log.debug("worker process %s stopped", proc.pid)
                proc.kill()
                proc.join(timeout=5.0)

    done: set[int] = set()
    for _ in range(3):  # a process started while the first ones were stopped is stopped in the next round
        procs = [proc for table in tables for proc in list(table.values()) if id(proc) not in done]
        if not procs:
            break
        reap(procs)
        done.update(id(proc) for proc in procs)
    for thread in threads:
        if thread is not None:
            thread.join(timeout=5.0)


__all__ = ["ViewSettings", "ViewResult", "ViewWorker", "iter_views", "split_cameras", "stop_pools", "stall_timeout_s",
           "STALL_TIMEOUT_ENV", "STALL_TIMEOUT_S"]
