"""A `silmocap run` killed outright (SIGKILL) keeps what it had written, but for about the last second."""
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.logread import read_log
from pipeline_helpers import signal_and_drain, wait_for_frame
from pipeline_session import make_session

REPO = str(Path(__file__).resolve().parents[1])


@pytest.mark.parametrize("temporal", [True, False])
def test_a_killed_run_keeps_all_but_about_the_last_second(tmp_path, temporal):
    root, _ = make_session(tmp_path / "sess", 120, n_cameras=3, video=False)
    delay = 0.02  # per written frame: the run's log then grows at 50 frames/s at most
    out = tmp_path / "out.mcap"
    cmd = [sys.executable, "-m", "pipeline.cli", "-q", "run", str(root), "-o", str(out), "--workers", "1"]
    if not temporal:
        cmd.append("--no-temporal")
    env = dict(os.environ, PYTHONPATH=REPO, SILMOCAP_TEST_FRAME_DELAY_S=str(delay))
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    last = signal_and_drain(proc, signal.SIGKILL, wait_for_frame(proc, 70))
    assert last >= 70, "the run ended before it could be killed mid-way"
    contents = read_log(out)
    frames = contents.poses.frames.tolist()
    assert contents.truncated and frames == list(range(len(frames)))
    # Chunks are flushed about once a second: of the frames written, at most ~1 s worth is lost.
    assert last + 1 - len(frames) <= 1.2 / delay
    assert len(frames) >= 10
