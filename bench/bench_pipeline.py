"""Pipeline throughput: 'silmocap solve' on exact synthetic observations, and 'silmocap run' on a rendered
session with one and two worker processes, each as a user runs it (a fresh process: imports and JIT included).

Options: ``--repeat=N`` (default 1; medians are reported), ``--session=PATH`` (default data/sample, else
/work/renders/mixed4).
"""
from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import option

REPO = Path(__file__).resolve().parents[1]



def _timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


OPTIONS = ("repeat", "session")  # what main() reads; python -m bench refuses others


def main(argv: list[str]) -> None:
    import numpy as np
    import tomli_w

    from data_tools.kinematics import forward, sample_poses
    from data_tools.synthetic import DEFAULT_BODY, exact_observations, random_rig
    from pipeline.session import load_session
    from solver.observations import observations_to_json

    repeat = int(option(argv, "repeat", "1"))
    default = REPO / "data" / "sample"
    if not (default / "calibration.toml").is_file():
        default = Path("/work/renders/mixed4")
    session = Path(option(argv, "session", str(default)))
    py = sys.executable
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        rng = np.random.default_rng(0)
        rig = random_rig(rng, 4)
        n = 2000
        params, _ = sample_poses(DEFAULT_BODY, n, rng)
        obs = exact_observations(rig, forward(DEFAULT_BODY, params), clip_to_image=True)
        (d / "c.toml").write_bytes(tomli_w.dumps(rig.to_dict()).encode())
        (d / "b.toml").write_bytes(tomli_w.dumps(DEFAULT_BODY.to_dict()).encode())
        (d / "o.json").write_text(json.dumps(observations_to_json(obs)))
        cmd = [py, "-m", "pipeline.cli", "-q", "solve", "--calibration", str(d / "c.toml"), "--body", str(d / "b.toml"),
               str(d / "o.json"), "-o", str(d / "s.mcap"), "--force"]
        t = statistics.median(_timed(cmd) for _ in range(repeat))
        rows.append(("solve", f"synthetic, 4 cameras", n, t, (d / "s.mcap").stat().st_size))
        if (session / "calibration.toml").is_file():
            s = load_session(session)
            for workers in (1, 2):
                out = d / f"r{workers}.mcap"
                cmd = [py, "-m", "pipeline.cli", "-q", "run", str(session), "-o", str(out), "--force", "--workers", str(workers)]
                t = statistics.median(_timed(cmd) for _ in range(repeat))
                rows.append((f"run --workers {workers}", f"{session.name}, {len(s.cameras)} cameras {s.rig.cameras[0].size[0]}x{s.rig.cameras[0].size[1]}",
                             s.n_frames, t, out.stat().st_size))
    print("| command | input | frames | wall s (median) | frames/s | log KiB/frame |")
    print("| --- | --- | ---: | ---: | ---: | ---: |")
    for name, what, n, t, size in rows:
        print(f"| {name} | {what} | {n} | {t:.1f} | {n / t:.1f} | {size / 1024 / n:.1f} |")
    print(f"\nrepeats: {repeat}; a fresh process per run (imports, JIT warm-up included). Command: python -m bench pipeline")
