from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from jaxshift.config import ConfigError, build, load_yaml, parse_override, to_dict


@dataclass(frozen=True)
class Schedule:
    lr: float = 0.1
    milestones: tuple[int, ...] = ()


@dataclass(frozen=True)
class Run:
    name: str
    schedule: Schedule = field(default_factory=Schedule)
    mode: Literal["reference", "autodiff"] = "reference"
    checkpoint: str | None = None
    weights: dict[str, float] = field(default_factory=dict)
    enabled: bool = True

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("name must not be empty")


def write(tmp_path, text: str):
    path = tmp_path / "run.yaml"
    path.write_text(text)
    return path


def test_round_trip_through_yaml_data(tmp_path):
    path = write(tmp_path, "name: a\nschedule:\n  lr: 1\n  milestones: [30, 50]\nmode: autodiff\nweights: {body: 0.5}\n")
    run = load_yaml(Run, path)
    assert run == Run("a", Schedule(1.0, (30, 50)), "autodiff", None, {"body": 0.5})
    assert isinstance(run.schedule.lr, float)
    assert build(Run, to_dict(run)) == run


@pytest.mark.parametrize(
    "text, message",
    [
        ("name: a\nschedule:\n  lr: fast\n", r"run.yaml:3: field 'schedule.lr': expected float, got str 'fast'"),
        ("name: a\nextra: 1\n", r"run.yaml:2: field 'extra': unknown key for Run; known keys: checkpoint"),
        ("schedule: {}\n", r"field 'name': required by Run but missing"),
        ("name: a\nmode: exact\n", r"run.yaml:2: field 'mode': expected one of 'reference', 'autodiff'"),
        ("name: a\nenabled: 1\n", r"field 'enabled': expected true or false, got int 1"),
        ("name: a\nschedule:\n  milestones: [30, x]\n", r"run.yaml:3: field 'schedule.milestones.1': expected int"),
        ("name: ''\n", r"field '<top level>': name must not be empty"),
        ("name: [unclosed\n", r"run.yaml:2: not valid YAML"),
        ("- a\n- b\n", r"run.yaml:1: expected a mapping at the top level"),
        # YAML itself keeps a duplicate key's last value silently; a config that says two things is refused.
        ("name: a\nenabled: true\nname: b\n", r"run.yaml:3: duplicate key 'name' \(first at line 1\)"),
        ("name: a\nschedule:\n  lr: 0.1\n  milestones: [3]\n  lr: 0.2\n",
         r"run.yaml:5: duplicate key 'schedule.lr' \(first at line 3\)"),
        ("name: a\nweights: {body: 1, hand: 2, body: 3}\n", r"run.yaml:2: duplicate key 'weights.body' \(first at line 2\)"),
        ("name: a\nweights:\n  1: 0.5\n  0x1: 0.7\n", r"run.yaml:4: duplicate key 'weights.0x1' \(first at line 3\)"),
        ("- name: a\n- name: b\n  mode: exact\n  name: c\n", r"run.yaml:4: duplicate key '1.name' \(first at line 2\)"),
    ],
)
def test_errors_name_file_line_and_field(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_yaml(Run, write(tmp_path, text))


def test_bool_is_not_an_int_and_strings_are_not_numbers():
    with pytest.raises(ConfigError, match="expected float, got bool"):
        build(Run, {"name": "a", "schedule": {"lr": True}})
    with pytest.raises(ConfigError, match="expected float, got str '0.1'"):
        build(Run, {"name": "a", "schedule": {"lr": "0.1"}})


def test_overrides_merge_before_validation(tmp_path):
    path = write(tmp_path, "name: a\nschedule:\n  lr: 0.1\n  milestones: [3]\n")
    run = load_yaml(Run, path, overrides=parse_override("schedule.lr=0.01"))
    assert run.schedule == Schedule(0.01, (3,))
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_override("schedule.lr")


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_yaml(Run, tmp_path / "absent.yaml")


def test_a_merge_key_may_be_overridden(tmp_path):
    # `<<` brings in a mapping's keys so that the ones given beside it replace them: not a duplicate.
    path = write(tmp_path, "name: a\nschedule:\n  <<: {lr: 0.5, milestones: [3]}\n  lr: 0.2\n")
    assert load_yaml(Run, path).schedule == Schedule(0.2, (3,))


def test_override_values_are_checked_like_files():
    with pytest.raises(ConfigError, match=r"override 'weights=\{a: 1, a: 2\}': duplicate key 'a'"):
        parse_override("weights={a: 1, a: 2}")
    with pytest.raises(ConfigError, match=r"override 'schedule.milestones=\[3': not valid YAML"):
        parse_override("schedule.milestones=[3")


def test_a_file_that_is_not_text_is_a_config_error(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_bytes(b"name: \xff\xfe\n")
    with pytest.raises(ConfigError, match=r"run.yaml: not a UTF-8 text file \(byte 6"):
        load_yaml(Run, path)
