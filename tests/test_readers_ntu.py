"""NTU RGB+D .skeleton reader: real samples (counts checked independently of the parser), body choice, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from data_tools.readers import READERS, ReadError
from data_tools.readers.common import OptionError
from data_tools.readers.ntu import parse_ntu_name, read_ntu_skeleton, select_bodies
from jaxshift.skeleton import LAYOUTS

SAMPLES = "data", "ntu_rgbd_samples", "skeletons"
# Bodies per frame, from the data README (independent of this parser).
README_BODIES = {
    "S001C001P001R001A001": 1, "S001C001P001R001A011": 1, "S001C003P008R002A058": 2,
    "S002C001P003R001A003": 1, "S003C001P015R001A034": 1, "S004C002P003R001A017": 1,
}


def body_line(body_id: int = 72057594037931101) -> str:
    return f"{body_id} 0 1 1 1 1 0 0.01 -0.25 2"


def joint_line(x: float, y: float, z: float, state: int = 2) -> str:
    return f"{x} {y} {z} 250.1 200.2 900.3 500.4 0.1 0.2 0.3 0.9 {state}"


def skeleton_text(frames: list[list[np.ndarray]], body_ids: list[list[int]] | None = None) -> str:
    """A .skeleton file: frames[t] = list of (25, 3) joint positions, one per body."""
    lines = [str(len(frames))]
    for t, bodies in enumerate(frames):
        lines.append(str(len(bodies)))
        for b, joints in enumerate(bodies):
            lines.append(body_line(body_ids[t][b] if body_ids else 100 + b))
            lines.append("25")
            lines.extend(joint_line(*point) for point in joints)
    return "\r\n".join(lines) + "\r\n"


def write(directory: Path, name: str, text: str) -> Path:
    path = directory / name
    path.write_text(text)
    return path


def moving_body(num_frames: int, offset: float, speed: float) -> list[np.ndarray]:
    base = np.linspace(0.1, 1.0, 75).reshape(25, 3)
    return [base + offset + speed * t for t in range(num_frames)]


def test_every_real_sample_has_the_right_frame_and_body_counts() -> None:
    root = shared_path(*SAMPLES)
    source = READERS["ntu"](root)
    sequences = {sequence.sample_id: sequence for sequence in source.sequences}
    assert source.failures == [] and sorted(sequences) == sorted(README_BODIES)
    for name, bodies in README_BODIES.items():
        text = (root / f"{name}.skeleton").read_text().splitlines()
        # Independent truth: the first line, and the body header lines (exactly 10 fields).
        body_lines = sum(1 for line in text if len(line.split()) == 10)
        sequence = sequences[name]
        assert sequence.num_frames == int(text[0])
        assert body_lines == bodies * sequence.num_frames
        present = sequence.mask.any(axis=2)  # (T, M)
        assert int(present.sum()) == body_lines
        assert sequence.joints.shape == (int(text[0]), 2, 25, 3)
        fields = parse_ntu_name(name)
        assert (sequence.label, sequence.subject, sequence.camera, sequence.setup, sequence.replication) == (
            fields.action - 1, fields.subject, fields.camera, fields.setup, fields.replication)
        assert np.isnan(sequence.joints[~sequence.mask]).all()


def test_the_two_person_sample_gives_two_bodies_in_every_frame() -> None:
    path = shared_path(*SAMPLES, "S001C003P008R002A058.skeleton")
    skeleton = read_ntu_skeleton(path)
    assert skeleton.num_frames == 70 and len(skeleton.body_ids) == 2
    joints, mask = select_bodies(skeleton)
    assert mask.all()
    first_line = path.read_text().splitlines()[4].split()
    first_joint = np.array([float(value) for value in first_line[:3]])
    assert any(np.allclose(joints[0, person, 0], first_joint) for person in range(2))


def test_body_layout_and_label_map_and_missing_list(tmp_path: Path) -> None:
    root = shared_path(*SAMPLES)
    metadata = shared_path("data", "ntu_rgbd_samples", "metadata")
    missing = write(tmp_path, "missing.txt", "header\nS001C001P001R001A011\n")
    source = READERS["ntu"](root, layout="body", missing_list=missing,
                            label_map=metadata / "nturgbd_120_label_map.txt")
    native = {s.sample_id: s for s in READERS["ntu"](root).sequences}
    sequences = list(source.sequences)
    assert [path for path, _ in source.skipped] == [str(root / "S001C001P001R001A011.skeleton")]
    assert len(sequences) == 5 and source.info.layout == "body" and len(source.info.class_names) == 60
    assert source.info.class_names[0] == "drink water"
    body = LAYOUTS["ntu"].groups["body"]
    for sequence in sequences:
        assert sequence.joints.shape[2:] == (15, 3)
        np.testing.assert_array_equal(sequence.mask, native[sequence.sample_id].mask[:, :, body])
        np.testing.assert_array_equal(sequence.joints, native[sequence.sample_id].joints[:, :, body])


def test_the_official_missing_list_parses() -> None:
    from data_tools.readers.ntu import read_missing_list

    names = read_missing_list(shared_path("data", "ntu_rgbd_samples", "metadata", "NTU_RGBD_samples_with_missing_skeletons.txt"))
    assert len(names) == 302 and "S001C002P005R002A008" in names


def test_the_two_most_energetic_bodies_are_kept(tmp_path: Path) -> None:
    frames = []
    still, slow, fast = moving_body(6, 5.0, 0.0), moving_body(6, 0.0, 0.01), moving_body(6, 1.0, 0.2)
    for t in range(6):
        frames.append([still[t], slow[t], fast[t]])
    path = write(tmp_path, "S001C002P003R004A005.skeleton", skeleton_text(frames))
    joints, mask = select_bodies(read_ntu_skeleton(path))
    np.testing.assert_allclose(joints[:, 0], np.stack(fast))
    np.testing.assert_allclose(joints[:, 1], np.stack(slow))
    assert mask.all()


def test_assign_by_body_id_follows_the_id_not_the_list_position(tmp_path: Path) -> None:
    first, second = moving_body(4, 0.0, 0.3), moving_body(4, 3.0, 0.01)
    frames = [[first[t], second[t]] if t % 2 == 0 else [second[t], first[t]] for t in range(4)]
    ids = [[1, 2] if t % 2 == 0 else [2, 1] for t in range(4)]
    path = write(tmp_path, "S001C001P001R001A001.skeleton", skeleton_text(frames, ids))
    joints, _ = select_bodies(read_ntu_skeleton(path), assign="body_id")
    np.testing.assert_allclose(joints[:, 0], np.stack(first))


def test_zero_joints_and_absent_bodies_are_missing_not_coordinates(tmp_path: Path) -> None:
    body = moving_body(3, 0.0, 0.1)
    body[1][4] = 0.0
    write(tmp_path, "S001C001P001R001A001.skeleton", skeleton_text([[body[0]], [body[1]], []]))
    source = READERS["ntu"](tmp_path)
    (sequence,) = list(source.sequences)
    assert not sequence.mask[1, 0, 4] and np.isnan(sequence.joints[1, 0, 4]).all()
    assert not sequence.mask[2].any() and not sequence.mask[:, 1].any()
    assert sequence.mask[0, 0].all()


def good_text() -> str:
    return skeleton_text([[b] for b in moving_body(2, 0.0, 0.1)])


BAD_FILES = {
    "empty": ("", "line 1"),
    "truncated": ("\n".join(good_text().splitlines()[:20]), "ends early"),
    "wrong joint count": (good_text().replace("\r\n25\r\n", "\r\n24\r\n", 1), "expected 25 joints"),
    "nan coordinate": (good_text().replace("0.1 ", "nan ", 1), "finite"),
    "inf coordinate": (good_text().replace("0.1 ", "inf ", 1), "finite"),
    "letters for frames": ("abc\n", "frame count"),
    "trailing content": (good_text() + "1\n", "unexpected content"),
    "short joint line": (good_text().replace(" 0.9 2\r\n", " 2\r\n", 1), "12 values"),
    "bad tracking state": (good_text().replace(" 0.9 2\r\n", " 0.9 7\r\n", 1), "trackingState"),
    "negative body count": ("1\n-1\n", "body count"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_raise_read_error_naming_file_and_line(tmp_path: Path, case: str) -> None:
    text, expected = BAD_FILES[case]
    path = write(tmp_path, "S001C001P001R001A001.skeleton", text)
    with pytest.raises(ReadError) as error:
        read_ntu_skeleton(path)
    message = str(error.value)
    assert str(path) in message and "line" in message and expected in message


def test_batch_reading_reports_and_skips_a_bad_file(tmp_path: Path) -> None:
    write(tmp_path, "S001C001P001R001A001.skeleton", good_text())
    write(tmp_path, "S001C001P001R001A002.skeleton", BAD_FILES["truncated"][0])
    write(tmp_path, "S001C001P001R001A099.skeleton", good_text())
    source = READERS["ntu"](tmp_path)
    assert [sequence.sample_id for sequence in source.sequences] == ["S001C001P001R001A001"]
    assert [Path(path).name for path, _ in source.failures] == [
        "S001C001P001R001A002.skeleton", "S001C001P001R001A099.skeleton"]
    assert "A099 outside A001..A060" in source.failures[1][1]


def test_bad_names_and_options_are_clear(tmp_path: Path) -> None:
    with pytest.raises(ReadError, match="SsssCcccPpppRrrrAaaa"):
        parse_ntu_name("drink.skeleton")
    with pytest.raises(ReadError, match="no .skeleton files"):
        READERS["ntu"](tmp_path)
    with pytest.raises(ValueError, match="layout"):
        READERS["ntu"](tmp_path, layout="wholebody")


def test_a_file_without_any_body_is_a_failure_not_an_empty_sample(tmp_path: Path) -> None:
    write(tmp_path, "S001C001P001R001A001.skeleton", "3\n0\n0\n0\n")
    source = READERS["ntu"](tmp_path)
    assert list(source.sequences) == []
    assert "no joint observed in any of 3 frames" in source.failures[0][1]


def test_untracked_joints_are_kept_by_default_and_masked_on_request(tmp_path: Path) -> None:
    text = good_text().replace(" 0.9 2\r\n", " 0.9 0\r\n", 1)  # joint 1 of frame 1: not tracked
    path = write(tmp_path, "S001C001P001R001A001.skeleton", text)
    kept, _ = select_bodies(read_ntu_skeleton(path))
    _, masked = select_bodies(read_ntu_skeleton(path), untracked="missing")
    assert np.isfinite(kept[0, 0, 0]).all() and not masked[0, 0, 0] and masked.sum() == 2 * 25 - 1


def test_a_coordinate_beyond_float32_is_a_failure_naming_line_joint_and_field(tmp_path: Path) -> None:
    # 1e39 is a finite float64 but infinite as float32: it must not turn into a "missing" joint.
    lines = good_text().split("\r\n")
    lines[6] = "1e39" + lines[6][lines[6].index(" "):]  # line 7: frame 1, body 1, joint 3, field x
    write(tmp_path, "S001C001P001R001A001.skeleton", "\r\n".join(lines))
    write(tmp_path, "S001C001P001R001A002.skeleton", good_text())
    source = READERS["ntu"](tmp_path)
    assert [sequence.sample_id for sequence in source.sequences] == ["S001C001P001R001A002"]
    ((path, message),) = source.failures
    assert path.endswith("A001.skeleton") and message.startswith(path)
    assert "line 7 (frame 1 of 2, body 1 of 1, joint 3 neck): x: '1e39' is beyond float32" in message


def test_the_largest_float32_is_still_a_coordinate(tmp_path: Path) -> None:
    lines = good_text().split("\r\n")
    lines[6] = "3.4028234e38" + lines[6][lines[6].index(" "):]
    path = write(tmp_path, "S001C001P001R001A001.skeleton", "\r\n".join(lines))
    assert read_ntu_skeleton(path).frames[0][0].position[2, 0] == 3.4028234e38


@pytest.mark.parametrize("options, expected", [
    ({"max_persons": "two"}, "option max_persons: got 'two'; expected an integer"),
    ({"max_persons": 0}, "option max_persons: got 0; expected an integer >= 1"),
    ({"layout": "foo"}, "option layout: got 'foo'; expected one of 'ntu', 'body'"),
    ({"assign": "order"}, "option assign: got 'order'; expected one of 'position', 'body_id'"),
    ({"fps": "fast"}, "option fps: got 'fast'; expected a finite number"),
    ({"num_classes": True}, "option num_classes: got True; expected an integer"),
])
def test_options_are_checked_before_any_file_is_read(tmp_path: Path, options: dict, expected: str) -> None:
    write(tmp_path, "S001C001P001R001A001.skeleton", good_text())
    with pytest.raises(OptionError) as error:
        READERS["ntu"](tmp_path, **options)
    assert str(error.value) == expected and error.value.name == next(iter(options))
