"""experiments.reproduce: presets, refusals, and the one report with every Chapter 6 table.

The pipeline itself (ten training runs) is far beyond a unit test's budget; it is run as a command
(`python -m experiments.reproduce --preset quick`). Here: the presets resolve to existing configs,
a bad preset or a non-empty output folder is refused, and the report assembles every table from
the pieces the steps produce.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments import fusion_search, reproduce, thesis
from jaxshift.config import ConfigError, build
from jaxshift.evaluate import Scores
from jaxshift.train_config import load_train_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("preset", ["smoke", "quick", "full"])
def test_presets_name_existing_configs_that_load_from_any_folder(preset, monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)  # not the checkout: shipped configs must still be found
    config, path = reproduce.load_preset(preset)
    assert config.preset == preset and path.exists()
    for name in (config.synth_hrc, config.synth_pretrain, config.hrc_build, config.pretrain_build):
        assert reproduce.config_path(name) == ROOT / name, name
    for stage in (config.pretrain, config.finetune):
        for group in config.groups:
            found = reproduce.config_path(stage.config.replace("{group}", group))
            train_config = load_train_config(found, [stage.overrides])
            assert train_config.data.path.endswith(f"_{group}.h5")
    assert set(config.groups) == set(thesis.NETWORKS)


def test_a_config_in_the_current_folder_comes_first_and_a_missing_one_names_both_places(
        monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)
    own = tmp_path / "data_tools" / "configs" / "synth_hrc.yaml"
    own.parent.mkdir(parents=True)
    own.write_text("world: hrc\n")
    assert reproduce.config_path("data_tools/configs/synth_hrc.yaml") == Path("data_tools/configs/synth_hrc.yaml")
    with pytest.raises(ConfigError, match="'mine.yaml' is neither in the current directory .* nor shipped"):
        reproduce.config_path("mine.yaml")


def test_bad_presets_and_non_empty_output_are_refused(tmp_path) -> None:
    with pytest.raises(ConfigError, match="no preset 'tiny'; presets: full, quick, smoke"):
        reproduce.load_preset("tiny")
    with pytest.raises(ConfigError, match="groups .'feet'. are not thesis joint groups"):
        build(reproduce.ReproduceConfig, {"preset": "x", "groups": ["body", "feet"]})
    with pytest.raises(ConfigError, match="must contain \\{group\\}"):
        build(reproduce.ReproduceConfig, {"preset": "x", "pretrain": {"config": "pretrain_body.yaml"}})
    (tmp_path / "old.txt").write_text("earlier run")
    config = build(reproduce.ReproduceConfig, {"preset": "x"})
    with pytest.raises(ConfigError, match="is not empty: choose another --out, or --resume"):
        reproduce.run(config, tmp_path / "preset.yaml", tmp_path)


def _fake_run(folder: Path, group: str, *, best_epoch: int, classes: int) -> dict:
    folder.mkdir(parents=True)
    records = [{"epoch": e, "val_top1": 10.0 * e, "val_top5": 20.0 * e} for e in (1, 2, 3)]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    config = {"epochs": 3, "data": {"split": "thesis", "batch_size": 24},
              "optim": {"lr": 0.1, "steps": [2], "momentum": 0.9}, "transfer": {"frozen_bn": "freeze"}}
    summary = {"best_epoch": best_epoch, "val_samples": 40, "learnable_blocks": ["l9", "l10", "fc"]}
    return {"config": config, "summary": summary, "run_dir": str(folder)}


def test_report_has_every_chapter_6_table_with_thesis_numbers(tmp_path) -> None:
    classes = ("PICK", "PLACE", "WAVE", "REST")
    rng = np.random.default_rng(0)
    ids = np.array([f"s6_{i}" for i in range(24)])
    labels = np.arange(24) % 4
    scores = {}
    for group in thesis.NETWORKS:
        keep = np.flatnonzero(rng.random(24) < (0.95 if group == "body" else 0.7))
        probabilities = rng.dirichlet(np.ones(4), size=len(keep))
        scores[group] = Scores(ids[keep], labels[keep], probabilities, classes, group)
    fusion_config = build(fusion_search.FusionSearchConfig,
                          {"networks": {g: {"scores": "x.npz"} for g in thesis.NETWORKS}, "search": {"step": 0.1}})
    fusion = fusion_search.fusion_report(scores, fusion_config)
    fusion_data = {k: v for k, v in fusion.items() if not k.startswith("_")} | {"confusion": {}}

    quality = {
        "num_sequences": 100, "msps": 30.5,
        "groups": {g: {"mzj": 1.5, "mfsf": 50.0, "valid": {"train": 40, "val": 9, "total": 49}} for g in thesis.NETWORKS},
    }
    runs = {g: _fake_run(tmp_path / g, g, best_epoch=2, classes=18) for g in thesis.NETWORKS}
    report = {
        "preset": "quick", "preset_file": "experiments/configs/reproduce_quick.yaml", "description": "test",
        "command": "python -m experiments.reproduce --preset quick",
        "machine": {"platform": "test", "cpus": 2, "jax": "0"},
        "quality_pretrain": quality, "quality_hrc": quality,
        "table_6_3": {g: reproduce.pretrain_result(r) for g, r in runs.items()},
        "table_6_5": {g: reproduce.hyper_parameters(r) for g, r in runs.items()},
        "fusion": fusion_data,
        "seconds": {"synthesize": 1.0, "total": 2.0},
    }
    assert report["table_6_3"]["body"] == {"top1": 20.0, "top5": 40.0, "num_samples": 40, "split": "thesis",
                                           "best_epoch": 2, "epochs": 3}
    assert report["table_6_5"]["body"]["learnable"] == ["l9", "l10"]
    markdown = "\n".join(reproduce.report_markdown(report))
    for table in ("6.1", "6.2", "6.3", "6.4", "6.5", "6.6", "6.7", "6.8"):
        assert f"## Table {table}:" in markdown, table
    assert "preset `quick`" in markdown
    # The thesis's figures sit beside ours: one per table.
    for figure in ("22.15%", "17817", "90.40", "449", "l7 l8 l9 l10", "62.22", "68.00", "76.54"):
        assert figure in markdown, figure
