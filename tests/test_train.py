"""fit(): transfer learning with frozen blocks, determinism, resume, divergence, validation before training.

Every run here fine-tunes the same tiny setup (hand layout V=12, T=8, batch 4, learnable l10 + fc),
so the whole module compiles one train step and one eval step.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxshift import checkpoint, model, run_folder, train
from jaxshift.config import ConfigError, build
from jaxshift.dataset import DatasetInfo, make_sequence, write_dataset
from jaxshift.train import fit
from jaxshift.train_config import TrainConfig, TrainingDiverged, TrainingError, load_train_config
from jaxshift.tree import flatten

pytestmark = pytest.mark.heavy  # compiles the network and trains (tiny shapes, one compilation shared)

LEARNABLE = ["l10", "fc"]


def write_hand_dataset(path: Path, *, frames: int = 8, classes: int = 3, samples: int = 16, layout: str = "hand") -> Path:
    """Class-dependent motion (so training has something to learn), 12 train + 4 val samples."""
    rng = np.random.default_rng(7)
    joints_per_layout = {"hand": 12, "body": 15}[layout]
    sequences, split = [], []
    for index in range(samples):
        label = index % classes
        t = np.linspace(0, 1, frames)[:, None, None, None]
        base = rng.normal(scale=0.1, size=(1, 1, joints_per_layout, 3))
        joints = (base + np.sin(2 * np.pi * (label + 1) * t) * 0.3 + rng.normal(scale=0.05, size=(frames, 1, joints_per_layout, 3)))
        sequences.append(make_sequence(f"seq{index:02d}", joints.astype(np.float32), label=label, subject=1 + index % 4))
        split.append("val" if index % 4 == 3 else "train")
    info = DatasetInfo(layout=layout, num_persons=1, class_names=tuple(f"action{k}" for k in range(classes)))
    return write_dataset(path, sequences, info, splits={"subjects": split})


def write_pretrained(path: Path, *, layout: str = "hand", joints: int = 12, classes: int = 5,
                     stream: str | None = None) -> Path:
    """A 'pre-trained' checkpoint: an init with moved BN statistics, so freezing them is observable."""
    config = model.ModelConfig(num_classes=classes, num_joints=joints)
    params, state = model.init(jax.random.key(3), config)
    state = jax.tree.map(lambda leaf: np.asarray(leaf) + (0.25 if np.asarray(leaf).dtype.kind == "f" else 7), state)
    checkpoint.save(path, params=jax.tree.map(np.asarray, params), state=state,
                    meta={"model_config": {"num_classes": classes, "num_joints": joints, "num_persons": 1,
                                           "in_channels": 3, "shift_gradient": "reference"},
                          "layout": layout, "class_names": [f"pre{k}" for k in range(classes)]}
                    | ({} if stream is None else {"stream": stream}))
    return path


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("world")
    return {"data": write_hand_dataset(root / "hand.h5"), "pretrained": write_pretrained(root / "pre.ckpt"), "root": root}


def config_dict(world: dict, **changes) -> dict:
    data = {
        "data": {"path": str(world["data"]), "split": "subjects", "batch_size": 4, "val_batch_size": 4, "prefetch": 1},
        "epochs": 2,
        "seed": 5,
        "optim": {"lr": 0.05},
        "transfer": {"checkpoint": str(world["pretrained"]), "learnable": LEARNABLE},
        "progress": False,
    }
    for key, value in changes.items():
        data[key] = {**data[key], **value} if isinstance(value, dict) and isinstance(data.get(key), dict) else value
    return data


def make_config(world: dict, **changes) -> TrainConfig:
    return build(TrainConfig, config_dict(world, **changes))


def weights(path: Path) -> dict[str, np.ndarray]:
    ckpt = checkpoint.load(path)
    return {**{f"params.{k}": np.asarray(v) for k, v in flatten(ckpt.params).items()},
            **{f"state.{k}": np.asarray(v) for k, v in flatten(ckpt.state).items()}}


def assert_identical(first: dict, second: dict) -> None:
    assert first.keys() == second.keys()
    different = [name for name in first if not np.array_equal(first[name], second[name])]
    assert not different, different[:5]


@pytest.fixture(scope="module")
def reference_run(world) -> dict:
    run_dir = world["root"] / "reference"
    result = fit(make_config(world), run_dir)
    return {"result": result, "run_dir": run_dir, "weights": weights(result.last_checkpoint)}


def test_run_folder_and_metrics(world, reference_run):
    run_dir, result = reference_run["run_dir"], reference_run["result"]
    assert sorted(p.name for p in run_dir.iterdir()) == ["best.ckpt", "config.yaml", "last.ckpt", "metrics.jsonl", "summary.json"]
    records = [json.loads(line) for line in result.metrics_path.read_text().splitlines()]
    assert [r["epoch"] for r in records] == [1, 2] and [r["step"] for r in records] == [3, 6]
    for key in ("train_loss", "train_top1", "val_loss", "val_top1", "val_top3", "lr", "train_samples_per_s"):
        assert all(np.isfinite(r[key]) for r in records), key
    summary = json.loads(result.summary_path.read_text())
    assert summary["status"] == "completed" and summary["steps"] == 6
    assert summary["best_val_top1"] == max(r["val_top1"] for r in records) == result.best_val_top1
    assert summary["learnable_blocks"] == LEARNABLE
    meta = checkpoint.load(result.best_checkpoint).meta
    assert meta["layout"] == "hand" and meta["class_names"] == ["action0", "action1", "action2"]
    assert meta["epoch"] == result.best_epoch and meta["model_config"]["num_classes"] == 3
    assert len(result.step_losses) == 6 and all(np.isfinite(result.step_losses))
    assert load_train_config(run_dir / "config.yaml") == make_config(world)  # what was written is the run's config


def test_frozen_blocks_bit_identical_and_classifier_replaced(world, reference_run):
    pretrained = weights(world["pretrained"])
    trained = reference_run["weights"]
    for name, value in trained.items():
        block = name.split(".")[1]
        if block in LEARNABLE:
            continue
        assert np.array_equal(value, pretrained[name]), f"{name} moved although {block} is frozen"
    assert trained["params.fc.weight"].shape == (3, 256) and pretrained["params.fc.weight"].shape == (5, 256)
    moved = [n for n in trained if n.startswith("params.l10.") and not np.array_equal(trained[n], pretrained[n])]
    assert len(moved) > 10
    # The learnable block's running statistics move; the frozen ones (freeze) stayed, checked above.
    assert not np.array_equal(trained["state.l10.tcn1.bn.running_mean"], pretrained["state.l10.tcn1.bn.running_mean"])


def test_frozen_bn_update_moves_frozen_statistics_only(world):
    result = fit(make_config(world, epochs=1, transfer={"frozen_bn": "update"}), world["root"] / "update_bn")
    pretrained, trained = weights(world["pretrained"]), weights(result.last_checkpoint)
    assert not np.array_equal(trained["state.l1.gcn1.bn.running_mean"], pretrained["state.l1.gcn1.bn.running_mean"])
    assert np.array_equal(trained["params.l1.gcn1.Linear_weight"], pretrained["params.l1.gcn1.Linear_weight"])


def test_same_config_and_seed_give_identical_weights(world, reference_run):
    again = fit(make_config(world), world["root"] / "again")
    assert_identical(weights(again.last_checkpoint), reference_run["weights"])
    assert again.step_losses == reference_run["result"].step_losses


def test_resume_after_interruption_matches_uninterrupted(world, reference_run, monkeypatch):
    run_dir = world["root"] / "interrupted"
    real_iterate = train.iterate
    calls = {"count": 0}

    def interrupting_iterate(*args, **kwargs):
        for batch in real_iterate(*args, **kwargs):
            calls["count"] += 1
            if calls["count"] == 5:  # epoch 2, batch 2 (evaluation draws its batches in jaxshift.steps)
                raise KeyboardInterrupt
            yield batch

    monkeypatch.setattr(train, "iterate", interrupting_iterate)
    with pytest.raises(KeyboardInterrupt):
        fit(make_config(world), run_dir)
    monkeypatch.setattr(train, "iterate", real_iterate)
    assert checkpoint.load(run_dir / "last.ckpt").meta["epoch"] == 1
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "interrupted"
    resumed = fit(make_config(world), run_dir, resume=True)
    assert_identical(weights(resumed.last_checkpoint), reference_run["weights"])
    assert [json.loads(line)["epoch"] for line in resumed.metrics_path.read_text().splitlines()] == [1, 2]
    # Resuming a finished run with more epochs continues it; with a changed recipe it is refused.
    with pytest.raises(TrainingError, match=r"differs from the run's config.yaml in: optim.lr: 0.05 -> 0.1"):
        fit(make_config(world, optim={"lr": 0.1}), run_dir, resume=True)


def copy_of_run(reference_run: dict, to: Path) -> Path:
    shutil.copytree(reference_run["run_dir"], to)
    return to


def test_resume_cleans_what_a_kill_left(world, reference_run, tmp_path, monkeypatch, capfd):
    # What a SIGKILL leaves (tests/test_crash.py makes it for real): a checkpoint's temporary (this
    # version's name and an earlier one's) and half a metrics line.
    run_dir = copy_of_run(reference_run, tmp_path / "killed")
    complete = (run_dir / "metrics.jsonl").read_bytes()
    with (run_dir / "metrics.jsonl").open("ab") as handle:
        handle.write(b'{"epoch": 3, "step": 9, "lr": 0.0')
    (run_dir / ".last.ckpt.0123abcd.partial.ckpt").write_bytes(b"x" * 2**20)
    (run_dir / ".best.ckpt.k2j_9x0q.ckpt").write_bytes(b"x" * 2**19)
    written = []
    real_atomic_write = run_folder.atomic_write

    def recording_atomic_write(path):
        written.append(Path(path).name)
        return real_atomic_write(path)

    monkeypatch.setattr(run_folder, "atomic_write", recording_atomic_write)
    capfd.readouterr()
    fit(make_config(world), run_dir, resume=True)  # the run is complete: nothing trains
    stderr = capfd.readouterr().err
    assert "removed .best.ckpt.k2j_9x0q.ckpt (0.5 MiB), left by a write that was interrupted" in stderr
    assert "removed .last.ckpt.0123abcd.partial.ckpt (1.0 MiB)" in stderr
    assert "metrics.jsonl:3: dropped an incomplete last line (33 bytes" in stderr
    assert (run_dir / "metrics.jsonl").read_bytes() == complete
    assert sorted(p.name for p in run_dir.iterdir()) == sorted(p.name for p in reference_run["run_dir"].iterdir())
    assert written[:2] == ["config.yaml", "metrics.jsonl"]  # both replaced atomically


def test_a_bad_metrics_line_before_the_last_is_an_error(world, reference_run, tmp_path):
    run_dir = copy_of_run(reference_run, tmp_path / "bad_metrics")
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    for replaced, message in (("{not json", r"metrics.jsonl:1: not a JSON line \(Expecting property name"),
                              ('{"step": 3}', r"metrics.jsonl:1: not a metrics record")):
        (run_dir / "metrics.jsonl").write_text("\n".join([replaced] + lines[1:]) + "\n")
        with pytest.raises(TrainingError, match=message):
            fit(make_config(world), run_dir, resume=True)


def test_resume_of_a_run_killed_before_its_first_checkpoint_starts_again(world, reference_run, tmp_path, capfd):
    # Killed while writing epoch 1's best.ckpt: config.yaml and epoch 1's metrics line exist, no last.ckpt.
    run_dir = tmp_path / "early"
    run_dir.mkdir()
    for name in ("config.yaml", "summary.json"):
        shutil.copy(reference_run["run_dir"] / name, run_dir / name)
    (run_dir / "metrics.jsonl").write_text((reference_run["run_dir"] / "metrics.jsonl").read_text().splitlines()[0] + "\n")
    with pytest.raises(TrainingError, match="already holds a run; continue it with --resume"):
        fit(make_config(world), run_dir)
    capfd.readouterr()
    resumed = fit(make_config(world), run_dir, resume=True)
    assert "no last.ckpt (the run stopped before its first epoch ended); starting it again at epoch 1" in capfd.readouterr().err
    assert_identical(weights(resumed.last_checkpoint), reference_run["weights"])
    assert [json.loads(line)["epoch"] for line in resumed.metrics_path.read_text().splitlines()] == [1, 2]


def test_resume_needs_a_last_ckpt_written_by_fit(world, reference_run, tmp_path):
    run_dir = copy_of_run(reference_run, tmp_path / "foreign_last")
    ckpt = checkpoint.load(run_dir / "last.ckpt")
    checkpoint.save(run_dir / "last.ckpt", params=ckpt.params, state=ckpt.state, opt_state=ckpt.opt_state,
                    meta={key: value for key, value in ckpt.meta.items() if key != "step"})
    with pytest.raises(TrainingError, match=r"last.ckpt: its meta lacks \['step'\]: not written by fit"):
        fit(make_config(world), run_dir, resume=True)


def test_nan_loss_stops_naming_the_step_and_keeps_last_good_checkpoint(world):
    # Epoch 2 runs at lr 0.05 * 1e30: the weights overflow and the loss turns NaN/inf.
    run_dir = world["root"] / "diverge"
    config = make_config(world, optim={"lr": 0.05, "steps": [1], "gamma": 1e30})
    with pytest.raises(TrainingDiverged, match=r"loss is (nan|inf|-inf) at step [4-6] \(epoch 2, batch [1-3] of 3\)"
                                               r".*last good checkpoint is .*last.ckpt \(epoch 1\)"):
        fit(config, run_dir)
    assert checkpoint.load(run_dir / "last.ckpt").meta["epoch"] == 1
    assert all(np.all(np.isfinite(v)) for v in weights(run_dir / "last.ckpt").values())
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "diverged"


def test_config_errors_before_training(world, tmp_path):
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text(f"data:\n  path: {world['data']}\nepochs: 2\noptim:\n  lr: fast\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:5: field 'optim.lr': expected float, got str 'fast'"):
        load_train_config(bad_yaml)
    bad_yaml.write_text(f"data:\n  path: {world['data']}\nepoch: 2\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:3: field 'epoch': unknown key for TrainConfig"):
        load_train_config(bad_yaml)
    with pytest.raises(ConfigError, match="exactly one of 'learnable'"):
        build(TrainConfig, config_dict(world, transfer={"train_last": 2}))
    with pytest.raises(ConfigError, match="learnable names unknown block"):
        build(TrainConfig, config_dict(world, transfer={"learnable": ["l11", "fc"]}))

    def refused(config: TrainConfig, match: str) -> None:
        run_dir = tmp_path / "never"
        with pytest.raises(TrainingError, match=match):
            fit(config, run_dir)
        assert not run_dir.exists(), "nothing may be written when the run is refused"

    body_ckpt = write_pretrained(tmp_path / "body.ckpt", layout="body", joints=15)
    refused(make_config(world, transfer={"checkpoint": str(body_ckpt)}),
            r"body.ckpt: the pre-trained checkpoint was trained on layout 'body' but the dataset has layout 'hand'")
    refused(make_config(world, transfer={"new_classifier": False, "learnable": LEARNABLE}),
            r"pre.ckpt: the pre-trained checkpoint has 5 classes .* but the dataset has 3")
    bone_ckpt = write_pretrained(tmp_path / "bone.ckpt", stream="bone")
    refused(make_config(world, transfer={"checkpoint": str(bone_ckpt)}),
            r"bone.ckpt: the pre-trained checkpoint was trained on the 'bone' input stream, not 'joint'")
    refused(make_config(world, transfer={"checkpoint": str(tmp_path / "missing.ckpt")}), "no such file")
    short = write_hand_dataset(tmp_path / "short.h5", frames=6)
    refused(make_config(world, data={"path": str(short)}), r"T=6 frames, not a multiple of 4")


def test_run_folder_guards(world, reference_run, tmp_path):
    with pytest.raises(TrainingError, match="already holds a run; continue it with --resume"):
        fit(make_config(world), reference_run["run_dir"])
    with pytest.raises(TrainingError, match="nothing to resume"):
        fit(make_config(world), tmp_path / "empty", resume=True)
    other = write_hand_dataset(tmp_path / "four.h5", classes=4)
    with pytest.raises(TrainingError, match="differs from the run's config.yaml in: data.path"):
        fit(make_config(world, data={"path": str(other)}), reference_run["run_dir"], resume=True)


def test_cli_exit_codes_and_depth_sweep_table(world, tmp_path, monkeypatch, capsys):
    from experiments import depth_sweep, finetune, pretrain

    config_path = tmp_path / "ft.yaml"
    import yaml

    config_path.write_text(yaml.safe_dump(config_dict(world)))
    assert finetune.main([str(config_path), "--set", "optim.lr=fast", "--run-dir", str(tmp_path / "r")]) == 2
    assert "field 'optim.lr': expected float" in capsys.readouterr().err
    no_transfer = dict(config_dict(world))
    no_transfer.pop("transfer")
    plain_path = tmp_path / "plain.yaml"
    plain_path.write_text(yaml.safe_dump(no_transfer))
    assert finetune.main([str(plain_path), "--run-dir", str(tmp_path / "r")]) == 2
    assert "needs a 'transfer' section" in capsys.readouterr().err
    assert pretrain.main([str(config_path), "--run-dir", str(tmp_path / "r"), "--resume"]) == 2

    seen = []

    def fake_fit(config, run_dir, *, resume=False):
        seen.append(config.transfer.learnable_blocks())
        run_dir.mkdir(parents=True)
        (run_dir / "summary.json").write_text(json.dumps({
            "status": "completed", "best_val_top1": 10.0 * len(seen), "best_epoch": 1, "last_val": {"top1": 5.0},
            "trainable_parameters": 1, "train_samples_per_s": 1.0}))
        (run_dir / "metrics.jsonl").write_text(json.dumps({"epoch": 1, "is_best": True, "val_top3": 50.0}) + "\n")

    monkeypatch.setattr(depth_sweep, "fit", fake_fit)
    assert depth_sweep.main([str(config_path), "--depths", "2,3", "--run-dir", str(tmp_path / "sweep")]) == 0
    assert seen == [("l9", "l10", "fc"), ("l8", "l9", "l10", "fc")]
    table = (tmp_path / "sweep" / "depth_sweep.md").read_text()
    assert "| l9, l10, fc | 2 | 10.00 | 1 | 5.00 | 50.00 |" in table
    assert json.loads((tmp_path / "sweep" / "depth_sweep.json").read_text())["rows"][1]["best_val_top1"] == 20.0
    assert depth_sweep.main([str(config_path), "--depths", "0,11"]) == 2
