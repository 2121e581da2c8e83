"""experiments.recognize: every protocol line answered in order (stdin), a loopback load test of the
TCP server (several clients, nothing lost or reordered, errors answered, memory flat, clean
SIGTERM), and the OpenPose-folder mode deciding as the library does on the same frames."""

from __future__ import annotations

import io
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import yaml

from experiments import recognize
from jaxshift import stream
from jaxshift.config import to_dict
from jaxshift.skeleton import OPENPOSE_HAND_POINTS, get_layout
from test_stream import PREPROCESS, WINDOW, save_network, recording

ROOT = Path(__file__).resolve().parents[1]
WHOLEBODY = get_layout("wholebody")
CLIENTS = 3
ROUNDS = 4
SERVER_TIMEOUT = 240  # seconds for the server subprocess to import JAX and compile, on a busy machine


@lru_cache(maxsize=None)
def _config_file(tmp: str) -> Path:
    """A single-network (body) recognition config and its checkpoint under ``tmp``."""
    folder = Path(tmp)
    checkpoint = save_network(folder / "body.ckpt", "body", seed=0)
    data = {"networks": {"body": str(checkpoint)}, "preprocess": to_dict(PREPROCESS), "window": {"frames": WINDOW}}
    path = folder / "recognition.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def config_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _config_file(str(tmp_path_factory.mktemp("recognize")))


@lru_cache(maxsize=None)
def _recogniser(path: str) -> stream.Recogniser:
    return stream.Recogniser.from_yaml(path)


def frame_lines(offset: float = 0.0) -> list[str]:
    """The test recording as protocol lines (missing joints as null), ids 0..T-1."""
    joints, mask, frame_time = recording()
    lines = []
    for t in range(len(frame_time)):
        rows = [[float(v) for v in joints[t, 0, j]] if mask[t, 0, j] else None for j in range(WHOLEBODY.num_joints)]
        lines.append(json.dumps({"id": t, "timestamp": float(frame_time[t]) + offset, "joints": rows}))
    return lines


MALFORMED = [
    "this is not json",
    '{"timestamp": 1.0}',
    '{"timestamp": 1.0, "joints": [[0, 0, NaN]]}',
    '[1, 2, 3]',
]


def test_stdin_answers_every_line_in_order(config_file: Path) -> None:
    lines = frame_lines()
    nan_joints = json.loads(lines[5])
    nan_joints["joints"][3] = [0.0, float("nan"), 0.0]
    huge_joints = json.loads(lines[5])
    huge_joints["joints"][0][0] = "HUGE"
    huge = json.dumps(huge_joints).replace('"HUGE"', "1e999")
    script = (lines[:5] + [MALFORMED[0], "", json.dumps(nan_joints), huge, lines[4], '{"type": "reset", "id": "r"}']
              + lines[5:8])
    out = io.StringIO()
    tally = recognize.Tally()
    recognize.serve_stdin(_recogniser(str(config_file)), io.StringIO("\n".join(script) + "\n"), out, tally)
    answers = [json.loads(line) for line in out.getvalue().splitlines()]
    assert answers[0]["type"] == "hello" and answers[0]["class_names"] == ["REST", "WAVE", "POINT"]
    assert answers[0]["window"] == {"frames": WINDOW, "seconds": None} and answers[0]["num_frames"] == 8
    answers = answers[1:]
    # The blank line (7) gets no answer; every other line exactly one, in order.
    assert [a["line"] for a in answers] == [1, 2, 3, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14]
    assert [a["type"] for a in answers] == ["decision"] * 5 + ["error"] * 4 + ["reset"] + ["decision"] * 3
    assert "not JSON" in answers[5]["error"]
    assert "NaN is not a JSON number" in answers[6]["error"]
    assert "non-finite coordinates at 1 joints (head)" in answers[7]["error"] and answers[7]["id"] == 5
    assert "not after the previous" in answers[8]["error"] and answers[8]["id"] == 4
    assert answers[9] == {"type": "reset", "line": 11, "id": "r"}
    # After the reset the window starts again: one frame cannot be decided.
    assert answers[10]["frames"] == 1 and answers[10]["label"] == "unknown" and answers[10]["case"] == "body_invalid"
    assert answers[4]["frames"] == 5 and answers[4]["label"] != "unknown" and answers[4]["id"] == 4
    assert (tally.decided, tally.unknown, tally.errors) == (4, 4, 4)


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for process {pid}")


def _start_server(config_file: Path) -> tuple[subprocess.Popen, int, list[str]]:
    process = subprocess.Popen([sys.executable, "-m", "experiments.recognize", str(config_file), "--tcp", "0"],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log: list[str] = []
    port: list[int] = []
    listening = threading.Event()

    def read_stderr() -> None:
        for line in process.stderr:
            log.append(line)
            if line.startswith("listening on "):
                port.append(int(line.rsplit(":", 1)[1]))
                listening.set()
        listening.set()

    threading.Thread(target=read_stderr, daemon=True).start()
    if not listening.wait(SERVER_TIMEOUT) or not port:
        process.kill()
        raise AssertionError(f"the server did not start: {''.join(log)}")
    return process, port[0], log


def _client(port: int, client: int, round_: int, results: dict) -> None:
    """Stream the recording with a malformed line after every 10th frame; read every answer."""
    lines, expected = [], []
    for index, line in enumerate(frame_lines(offset=1000.0 * round_)):
        lines.append(line)
        expected.append(("decision", index))
        if index % 10 == 9:
            lines.append(MALFORMED[(index // 10) % len(MALFORMED)])
            expected.append(("error", None))
    with socket.create_connection(("127.0.0.1", port), timeout=120) as connection:
        reader = connection.makefile("r", encoding="utf-8")
        hello = json.loads(reader.readline())
        connection.sendall(("\n".join(lines) + "\n").encode())
        answers = [json.loads(reader.readline()) for _ in lines]
    results[client, round_] = (hello, expected, answers)


def test_loopback_load_several_clients_nothing_lost_or_reordered(config_file: Path) -> None:
    process, port, log = _start_server(config_file)
    try:
        rss = []
        for round_ in range(ROUNDS):
            results: dict = {}
            threads = [threading.Thread(target=_client, args=(port, client, round_, results)) for client in range(CLIENTS)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join(timeout=180)
            assert len(results) == CLIENTS, f"round {round_}: {CLIENTS - len(results)} clients did not finish"
            for (client, _), (hello, expected, answers) in sorted(results.items()):
                assert hello["type"] == "hello"
                got = [(a["type"], a.get("id")) for a in answers]
                assert got == expected, f"client {client} round {round_}"
                assert [a["line"] for a in answers] == list(range(1, len(expected) + 1))
                decisions = [a for a in answers if a["type"] == "decision"]
                # Each client has its own window: it fills to WINDOW frames whatever the others send.
                assert [d["frames"] for d in decisions[:WINDOW + 2]] == list(range(1, WINDOW + 1)) + [WINDOW] * 2
            rss.append(_rss_kib(process.pid))
        # Memory flat: after the first round (compiled, warm) it may not keep growing.
        assert max(rss[1:]) - rss[0] < 24 * 1024, f"server RSS per round (KiB): {rss}"
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=60) == 0
        time.sleep(0.2)
        text = "".join(log)
        frames = ROUNDS * CLIENTS * len(frame_lines())
        assert "stopped: signal received" in text
        assert f"{ROUNDS * CLIENTS} clients, {frames} frames" in text
        assert f"{ROUNDS * CLIENTS * 4} errors answered" in text
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def _openpose_file(folder: Path, number: int, joints: np.ndarray, mask: np.ndarray) -> None:
    """One OpenPose --write_json 3D frame (millimetres) of the wholebody joints (39, 3), mask (39,)."""
    def part(rows: list[int], points: tuple[int, ...], count: int) -> list[float]:
        values = np.zeros((count, 4))
        for joint, point in zip(rows, points):
            if mask[joint]:
                values[point] = [*(1000.0 * joints[joint]), 0.9]
        return values.reshape(-1).tolist()

    body = list(WHOLEBODY.groups["body"])
    person = {"pose_keypoints_3d": part(body, tuple(range(15)), 25),
              "hand_left_keypoints_3d": part(list(WHOLEBODY.groups["left_hand"]), OPENPOSE_HAND_POINTS, 21),
              "hand_right_keypoints_3d": part(list(WHOLEBODY.groups["right_hand"]), OPENPOSE_HAND_POINTS, 21)}
    (folder / f"take_{number:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": [person]}))


def test_openpose_dir_mode_decides_as_the_library(config_file: Path, tmp_path: Path) -> None:
    joints, mask, _ = recording()
    count = 16
    for number in range(count):
        _openpose_file(tmp_path, number, joints[number, 0], mask[number, 0])
    result = subprocess.run(
        [sys.executable, "-m", "experiments.recognize", str(config_file), "--openpose-dir", str(tmp_path),
         "--idle-seconds", "1", "--source-set", "variant=3d", "--source-set", "scale_3d=0.001",
         "--source-set", "fps=30"],
        cwd=ROOT, capture_output=True, text=True, timeout=SERVER_TIMEOUT)
    assert result.returncode == 0, result.stderr
    answers = [json.loads(line) for line in result.stdout.splitlines()]
    assert [a["frame"] for a in answers] == list(range(1, count + 1))
    live = _recogniser(str(config_file)).stream()
    for number, answer in enumerate(answers):
        observed = mask[number, 0]
        frame = stream.Frame(np.where(observed[:, None], joints[number, 0], 0), 0.9 * observed, number / 30.0)
        expected = live.push(frame)
        assert answer["label"] == expected.label and answer["case"] == expected.case
        if expected.decided:
            np.testing.assert_allclose(answer["fused"], expected.fused, atol=1e-5)
    assert sum(a["label"] != "unknown" for a in answers) == count - 2
    assert f"{count} frames: {count - 2} decided, 2 unknown" in result.stderr


def test_cli_errors_are_reported_not_raised(config_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("networks: {body: nowhere.ckpt}\npreprocess: {num_frames: 8}\nwindow: {frames: 4}\n")
    assert recognize.main([str(bad), "--stdin"]) == 2
    assert "nowhere.ckpt: no such checkpoint file" in capsys.readouterr().err
    assert recognize.main([str(config_file), "--stdin", "--set", "smoothing=2"]) == 2
    assert "smoothing must be within [0, 1)" in capsys.readouterr().err


def test_video_mode_decides_every_image_and_labels_the_annotation(config_file: Path, monkeypatch: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from types import SimpleNamespace

    from data_tools import live_sources

    frames = list(stream.frames_from_sequence(*recording()))[:6]
    samples = [SimpleNamespace(index=k, frame=frame, found=("body",) if k else (), seconds=0.01)
               for k, frame in enumerate(frames)]
    drawn: list[str] = []

    def annotate(samples_in, output, *, label_of):
        drawn.extend(label_of(sample) for sample in samples_in)
        return len(drawn)

    monkeypatch.setattr(live_sources, "video_samples", lambda source, **options: iter(samples))
    monkeypatch.setattr(live_sources, "annotate_video", annotate)
    out = io.StringIO()
    tally = recognize.Tally()
    recognize.run_video(_recogniser(str(config_file)), "clip.avi", {}, Path("out.mp4"), out, tally, threading.Event())
    answers = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [a["frame"] for a in answers] == [1, 2, 3, 4, 5, 6]
    assert drawn[:2] == ["unknown (body_invalid)"] * 2
    assert drawn[2:] == [f"{a['label']} {a['score']:.2f}" for a in answers[2:]]
    assert "6 images, a body found in 5" in capsys.readouterr().err


def test_a_misspelled_source_option_fails_before_compiling(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert recognize.main(["no_such_config.yaml", "--openpose-dir", str(tmp_path), "--source-set", "fsp=30"]) == 2
    error = capsys.readouterr().err
    assert "--source-set" in error and "fsp" in error
