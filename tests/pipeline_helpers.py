"""Helpers of the pipeline tests: synthetic inputs on disk and reading logs back."""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, exact_observations, random_rig
from solver.camera import Rig
from solver.observations import Observations, observations_to_json


def write_toml(path: Path, doc: dict) -> Path:
    path.write_bytes(tomli_w.dumps(doc).encode("utf-8"))
    return path


def solve_inputs(folder: Path, n_frames: int = 12, *, n_cameras: int = 4, seed: int = 5,
                 size: tuple[int, int] = (640, 480)) -> tuple[Rig, Observations, np.ndarray]:
    """calibration.toml, body.toml and obs.json of exact observations in ``folder``; returns rig, obs, truth (F, 15, 3)."""
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, n_cameras, size=size)
    params, _ = sample_poses(DEFAULT_BODY, n_frames, rng)
    truth = forward(DEFAULT_BODY, params)
    obs = exact_observations(rig, truth, clip_to_image=True)
    write_toml(folder / "calibration.toml", rig.to_dict())
    write_toml(folder / "body.toml", DEFAULT_BODY.to_dict())
    (folder / "obs.json").write_text(json.dumps(observations_to_json(obs)))
    return rig, obs, truth


class _JsonFactory:
    def decoder_for(self, encoding: str, schema: Any):
        return json.loads if encoding == "json" else None


def read_messages(path: Path) -> tuple[dict[str, list[tuple[int, Any]]], dict[str, Any]]:
    """Every message of a finished log decoded: topic -> [(log_time_ns, message)], and the schemas by topic."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    schemas: dict[str, Any] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), _JsonFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out[channel.topic].append((message.log_time, decoded))
            schemas[channel.topic] = schema
    return dict(out), schemas


def foxglove_schema_problems(schema: dict, path: str = "") -> list[str]:
    """What Foxglove's JSON-schema reader (``parseJsonSchema`` of foxglove/studio, mcap-support) would reject."""
    problems = []
    if schema.get("type") != "object":
        return [f"{path or 'root'}: expected type object, got {schema.get('type')!r}"]
    props = schema.get("properties")
    if not isinstance(props, dict):
        return [f"{path or 'root'}: an object needs properties"]
    for name, field in props.items():
        where = f"{path}.{name}"
        if "oneOf" in field:
            if not all(isinstance(alt.get("const"), (int, float)) for alt in field["oneOf"]):
                problems.append(f"{where}: oneOf alternatives must be numeric consts")
            continue
        t = field.get("type")
        if t in ("boolean", "number", "integer"):
            continue
        if t == "string":
            if field.get("contentEncoding") not in (None, "base64"):
                problems.append(f"{where}: unsupported contentEncoding")
        elif t == "object":
            problems += foxglove_schema_problems(field, where)
        elif t == "array":
            item = field.get("items", {})
            if item.get("type") == "object":
                problems += foxglove_schema_problems(item, where + "[]")
            elif item.get("type") not in ("boolean", "string", "number", "integer"):
                problems.append(f"{where}: unsupported array item type {item.get('type')!r}")
        else:
            problems.append(f"{where}: unsupported type {t!r}")
    return problems


def wait_for_frame(proc, n: int) -> int:
    """Read a ``SILMOCAP_TEST_FRAME_DELAY_S`` process's stderr until it wrote frame ``n``; the last frame seen."""
    last = -1
    for line in proc.stderr:
        if line.startswith("wrote frame "):
            last = int(line.split()[-1])
            if last >= n:
                break
    return last


def signal_and_drain(proc, sig: int, last: int) -> int:
    """Send ``sig``, read the rest of stderr, reap the process; the last frame it reported written."""
    try:
        proc.send_signal(sig)
        rest = proc.stderr.read()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    return max([last, *(int(x.split()[-1]) for x in rest.splitlines() if x.startswith("wrote frame "))])
