"""The thesis's Chapter 6 on the built-in synthetic world, end to end, in one command.

    python -m experiments.reproduce --preset quick [--out results/reproduce_quick]
    python -m experiments.reproduce --preset full  [--out results/reproduce_full]

Steps (each a library call, no subprocess): synthesize the two raw worlds (data_tools.synthesize),
report their data quality (data_tools.stats: Tables 6.1, 6.2, 6.4), build the five joint-group
datasets of each (data_tools.build with hrc_groups.yaml / pretrain_groups.yaml), pre-train five
networks (Table 6.3), fine-tune them (Tables 6.5, 6.6), fuse body+hands and body+left+right
(Tables 6.7, 6.8, experiments.fusion_search), and write ONE report, ``OUT/report.md`` and
``OUT/report.json``, with our numbers next to the thesis's. A preset with a ``partial`` section
(the ``full`` one) adds the partial-skeleton table (experiments.partial on the same HRC world:
coverage and top-1 of the discard rule, gap filling, mask-aware training and coverage fusion).

A preset is a YAML file (experiments/configs/reproduce_<preset>.yaml, or any path) that names the
configs of each step and the overrides that size them; the report says which preset made it.
``--resume`` keeps finished steps of an earlier run in the same OUT (and continues unfinished
training runs) instead of refusing a non-empty folder.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import jax
import yaml

from experiments import fusion_search, thesis
from jaxshift.config import ConfigError, build, load_yaml, merge, to_dict
from jaxshift.scoring import score_checkpoint

CONFIGS = Path(__file__).resolve().parent / "configs"
# The folder that holds the experiments and data_tools packages (the checkout, or site-packages).
PROJECT_ROOT = CONFIGS.parent.parent


def config_path(path: str) -> Path:
    """A config named in a preset: absolute, relative to the current directory, or else one shipped
    with jaxshift (relative to PROJECT_ROOT, e.g. data_tools/configs/synth_hrc.yaml), in that order."""
    candidate = Path(path)
    if candidate.is_absolute() or candidate.exists():
        return candidate
    shipped = PROJECT_ROOT / candidate
    if shipped.exists():
        return shipped
    raise ConfigError(f"config '{path}' is neither in the current directory ({Path.cwd()}) nor shipped ({shipped})")


@dataclass(frozen=True)
class TrainingStage:
    """config: a TrainConfig YAML with ``{group}`` for the joint group (e.g.
    experiments/configs/finetune_{group}.yaml). overrides: nested mapping applied to every group's
    config (e.g. {epochs: 3}); group_overrides: group -> mapping, applied after it."""

    config: str
    overrides: dict[str, Any] = field(default_factory=dict)
    group_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass(frozen=True)
class PartialStage:
    """The partial-skeleton protocol on the preset's HRC world: config is an experiments.partial
    YAML (its ``raw`` and ``out_dir`` are set by the pipeline); overrides are merged into it."""

    config: str = "experiments/configs/partial_hrc.yaml"
    overrides: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ReproduceConfig:
    """One reproduction preset. Config paths are resolved by :func:`config_path`; outputs go under
    the command's ``--out``."""

    preset: str
    description: str = ""
    synth_hrc: str = "data_tools/configs/synth_hrc.yaml"
    synth_pretrain: str = "data_tools/configs/synth_pretrain.yaml"
    hrc_build: str = "data_tools/configs/hrc_groups.yaml"
    pretrain_build: str = "data_tools/configs/pretrain_groups.yaml"
    build_overrides: tuple[str, ...] = ()
    groups: tuple[str, ...] = thesis.NETWORKS
    pretrain: TrainingStage = field(default_factory=lambda: TrainingStage("experiments/configs/pretrain_{group}.yaml"))
    finetune: TrainingStage = field(default_factory=lambda: TrainingStage("experiments/configs/finetune_{group}.yaml"))
    fusion: dict[str, Any] = field(default_factory=dict)
    partial: PartialStage | None = None
    compilation_cache: str | None = "results/jax_cache"

    def __post_init__(self) -> None:
        unknown = [g for g in self.groups if g not in thesis.NETWORKS]
        if unknown:
            raise ValueError(f"groups {unknown} are not thesis joint groups: {list(thesis.NETWORKS)}")
        for stage, name in ((self.pretrain, "pretrain"), (self.finetune, "finetune")):
            if "{group}" not in stage.config:
                raise ValueError(f"{name}.config '{stage.config}' must contain {{group}}")
            extra = [g for g in stage.group_overrides if g not in self.groups]
            if extra:
                raise ValueError(f"{name}.group_overrides names groups {extra} that are not in groups {list(self.groups)}")


def load_preset(preset: str) -> tuple[ReproduceConfig, Path]:
    """``smoke`` / ``quick`` / ``full`` (experiments/configs/reproduce_<name>.yaml) or a YAML path."""
    path = Path(preset)
    if not path.suffix:
        path = CONFIGS / f"reproduce_{preset}.yaml"
        if not path.exists():
            known = sorted(p.stem.removeprefix("reproduce_") for p in CONFIGS.glob("reproduce_*.yaml"))
            raise ConfigError(f"no preset '{preset}'; presets: {', '.join(known)} (or give a YAML path)")
    return load_yaml(ReproduceConfig, path), path


class _Log:
    """Step headings and wall times, printed as they happen and kept for the report."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.started = time.perf_counter()

    @contextlib.contextmanager
    def step(self, name: str) -> Iterator[None]:
        print(f"== {name}", file=sys.stderr, flush=True)
        start = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - start
        print(f"== {name}: {self.seconds[name]:.1f} s", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------
# Steps


def _synthesize(config_file: str, out_dir: Path, resume: bool) -> Path:
    from data_tools.synthesize import synthesize
    from data_tools.synthetic.generator import SynthConfig

    synth = load_yaml(SynthConfig, config_path(config_file))
    path = out_dir / f"{synth.stem}_wholebody.h5"
    if resume and path.exists():
        return path
    return synthesize(synth, out_dir, show_progress=False).path


def _build(config_file: str, raw: Path, output: str, overrides: Sequence[str], resume: bool,
           groups: Sequence[str]) -> dict[str, Path]:
    from data_tools.build import build_datasets, load_config

    config = load_config(config_path(config_file), [f"source.path={raw}", f"output={output}", f"groups={list(groups)}", *overrides])
    paths = {group: config.output_path(group) for group in config.groups}
    if not (resume and all(path.exists() for path in paths.values())):
        build_datasets(config, show_progress=False)
    return paths


def _quality(raw: Path, split: str | None, groups: Sequence[str]) -> dict[str, Any]:
    from data_tools.stats import quality_report

    report = quality_report(raw, split=split, groups=list(groups))
    return report.to_dict()


def _train(stage: TrainingStage, group: str, extra: dict[str, Any], run_dir: Path, resume: bool) -> dict[str, Any]:
    """Train one network (or keep a finished run with ``resume``); returns its resolved config and summary."""
    from jaxshift.train import fit
    from jaxshift.train_config import load_train_config

    overrides = [stage.overrides, stage.group_overrides.get(group, {}), extra]
    config = load_train_config(config_path(stage.config.replace("{group}", group)), overrides)
    summary_path = run_dir / "summary.json"
    finished = summary_path.exists() and json.loads(summary_path.read_text()).get("status") == "completed"
    if not (resume and finished):
        fit(config, run_dir, resume=resume and (run_dir / "last.ckpt").exists())
    summary = json.loads(summary_path.read_text())
    return {"config": to_dict(config), "summary": summary, "run_dir": str(run_dir)}


def _score(run: dict[str, Any], name: str) -> Any:
    data = run["config"]["data"]
    return score_checkpoint(
        Path(run["run_dir"]) / "best.ckpt", data["path"], split=data["split"], subset=data["val_subset"],
        batch_size=data["val_batch_size"], name=name,
    )


def run(config: ReproduceConfig, preset_path: Path, out: Path, *, resume: bool = False) -> dict[str, Any]:
    """The whole pipeline into ``out``; returns the report data (also written as report.json/.md)."""
    if out.exists() and any(out.iterdir()) and not resume:
        raise ConfigError(f"{out} is not empty: choose another --out, or --resume to keep its finished steps")
    out.mkdir(parents=True, exist_ok=True)
    if config.compilation_cache:
        # Compiling the train steps dominates a small preset's time; left and right hand share their
        # programs within a run, and a second run finds every program compiled.
        jax.config.update("jax_compilation_cache_dir", config.compilation_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    log = _Log()
    groups = config.groups
    synthetic, data, runs = out / "data" / "synthetic", out / "data", out / "runs"
    report: dict[str, Any] = {
        "preset": config.preset,
        "preset_file": str(preset_path),
        "description": config.description,
        "command": " ".join(["python -m experiments.reproduce"] + sys.argv[1:]),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__,
                    "devices": [str(d) for d in jax.devices()]},
        "config": to_dict(config),
    }

    with log.step("synthesize"):
        hrc_raw = _synthesize(config.synth_hrc, synthetic, resume)
        pretrain_raw = _synthesize(config.synth_pretrain, synthetic, resume)
    with log.step("data quality (data_tools.stats)"):
        report["quality_pretrain"] = _quality(pretrain_raw, None, groups)
        report["quality_hrc"] = _quality(hrc_raw, "subjects", groups)
    with log.step("build group datasets"):
        hrc = _build(config.hrc_build, hrc_raw, str(data / "hrc_{group}.h5"), config.build_overrides, resume, groups)
        pretrain = _build(config.pretrain_build, pretrain_raw, str(data / "pretrain_{group}.h5"),
                          config.build_overrides, resume, groups)

    pretrained: dict[str, dict[str, Any]] = {}
    for group in groups:
        with log.step(f"pre-train {group}"):
            pretrained[group] = _train(config.pretrain, group, {"data": {"path": str(pretrain[group])}},
                                       runs / f"pretrain_{group}", resume)
    finetuned: dict[str, dict[str, Any]] = {}
    for group in groups:
        source = str(Path(pretrained[group]["run_dir"]) / "best.ckpt")
        with log.step(f"fine-tune {group}"):
            finetuned[group] = _train(
                config.finetune, group, {"data": {"path": str(hrc[group])}, "transfer": {"checkpoint": source}},
                runs / f"finetune_{group}", resume,
            )

    # Table 6.3 from the trainer's own evaluation of the best epoch on the test split (same top-k
    # tie rule as jaxshift.evaluate), which spares five more compilations of a scoring function.
    report["table_6_3"] = {group: pretrain_result(pretrained[group]) for group in groups}
    with log.step("score fine-tuned networks and fuse"):
        scores = {group: _score(finetuned[group], group) for group in groups}
        # A real fusion_search config: `python -m experiments.fusion_search OUT/fusion/fusion.yaml`
        # redoes this step from the checkpoints.
        fusion_dict = merge({
            "networks": {g: {"checkpoint": str(Path(finetuned[g]["run_dir"]) / "best.ckpt"), "dataset": str(hrc[g])}
                         for g in groups},
            "split": finetuned[groups[0]]["config"]["data"]["split"],
            "subset": finetuned[groups[0]]["config"]["data"]["val_subset"],
            "out_dir": str(out / "fusion"),
            "title": f"Fusion ({config.preset} preset)",
        }, config.fusion)
        fusion_config = build(fusion_search.FusionSearchConfig, fusion_dict, source=f"{preset_path}: fusion")
        (out / "fusion").mkdir(parents=True, exist_ok=True)
        (out / "fusion" / "fusion.yaml").write_text(yaml.safe_dump(fusion_dict, sort_keys=False))
        fusion = fusion_search.fusion_report(scores, fusion_config)
        fusion_data = fusion_search.write_outputs(fusion, scores, out / "fusion")
    report["table_6_5"] = {group: hyper_parameters(finetuned[group]) for group in groups}
    report["training"] = {
        "pretrain": {g: run_["summary"] for g, run_ in pretrained.items()},
        "finetune": {g: run_["summary"] for g, run_ in finetuned.items()},
    }
    report["fusion"] = fusion_data
    if config.partial is not None:
        with log.step("partial skeletons (experiments.partial)"):
            report["partial"] = partial_result(config.partial, hrc_raw, out / "partial")
    report["seconds"] = dict(log.seconds) | {"total": time.perf_counter() - log.started}
    (out / "report.json").write_text(json.dumps(report, indent=2, ensure_ascii=False) + "\n")
    (out / "report.md").write_text("\n".join(report_markdown(report)) + "\n")
    return report


def partial_result(stage: PartialStage, raw: Path, out_dir: Path) -> dict[str, Any]:
    """The partial-skeleton table on the preset's raw HRC world; finished builds and runs are reused."""
    from experiments import partial
    from jaxshift.config import read_yaml

    data, _ = read_yaml(config_path(stage.config))
    data = merge(merge(data, stage.overrides), {"raw": str(raw.resolve()), "out_dir": str(out_dir.resolve())})
    spec = build(partial.PartialConfig, data, source=f"{stage.config} (partial)")
    # The protocol resolves its template config like the preset's configs: shipped when not local.
    spec = dataclasses.replace(spec, train=str(config_path(spec.train).resolve()))
    return partial.run(spec, base=Path("/"), show_progress=False)


def pretrain_result(run_: dict[str, Any]) -> dict[str, Any]:
    """Table 6.3's row of one pre-training run: the validation top-1/top-5 of its best epoch."""
    summary = run_["summary"]
    from jaxshift.run_folder import read_metrics

    records, _ = read_metrics(Path(run_["run_dir"]) / "metrics.jsonl")
    best = next(record for record in records if record["epoch"] == summary["best_epoch"])
    return {
        "top1": best["val_top1"], "top5": best.get("val_top5"), "num_samples": summary["val_samples"],
        "split": run_["config"]["data"]["split"], "best_epoch": summary["best_epoch"], "epochs": run_["config"]["epochs"],
    }


def hyper_parameters(run_: dict[str, Any]) -> dict[str, Any]:
    """Table 6.5's row of one fine-tuning run (its resolved config and summary)."""
    config, summary = run_["config"], run_["summary"]
    transfer = config.get("transfer") or {}
    return {
        "lr": config["optim"]["lr"],
        "step": list(config["optim"]["steps"]),
        "momentum": config["optim"]["momentum"],
        "batch_size": config["data"]["batch_size"],
        "learnable": [b for b in summary.get("learnable_blocks", []) if b != "fc"]
        if isinstance(summary.get("learnable_blocks"), list) else summary.get("learnable_blocks"),
        "epoch": summary["best_epoch"],
        "epochs": config["epochs"],
        "frozen_bn": transfer.get("frozen_bn"),
    }


# ----------------------------------------------------------------------------------------------
# The report


def _cell(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.2f}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(str(v) for v in value) + "]"
    return str(value)


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in rows]
    return lines


def report_markdown(report: dict[str, Any]) -> list[str]:
    groups = list(report["table_6_3"])
    display = thesis.DISPLAY
    seconds = report["seconds"]
    lines = [
        f"# Thesis Chapter 6 on the synthetic world: preset `{report['preset']}`",
        "",
        f"Made by `{report['command']}` with preset file `{report['preset_file']}`"
        + (f" ({report['description']})" if report["description"] else "") + ".",
        f"Machine: {report['machine']['platform']}, {report['machine']['cpus']} CPUs, jax {report['machine']['jax']}. "
        f"Total wall time {seconds['total']:.0f} s."
        + (f" XLA compilation cache: `{report['config']['compilation_cache']}` (compiling the train steps is most of"
           " a small preset's time; a second run reuses the compiled programs)."
           if report.get("config", {}).get("compilation_cache") else ""),
        "",
        "Our data is the built-in synthetic world (data_tools.synthetic), not NTU RGB+D or the IAS-Lab "
        "recordings: the numbers show that the pipeline runs and behaves like the thesis's, not that they "
        "reproduce its values. Thesis values are in the columns marked *thesis*.",
        "",
    ]
    quality_pretrain = report["quality_pretrain"]
    lines += [
        "## Table 6.1: skeleton quality of the pre-training set",
        "",
        f"Our synthetic pre-training world ({quality_pretrain['num_sequences']} sequences, MSPS "
        f"{quality_pretrain['msps']:.2f}) next to the thesis's OpenPose / OpenPifPaf on NTU RGB+D.",
        "",
    ]
    rows = []
    for group in groups:
        ours = quality_pretrain["groups"][group]
        theirs = {metric: (openpose, pifpaf) for metric, openpose, pifpaf in thesis.TABLE_6_1[group]}
        if group == "wholebody":
            rows.append([display[group], "MSPS", f"{quality_pretrain['msps']:.2f}", *theirs["MSPS"]])
        rows.append([display[group], "MZJ", f"{ours['mzj']:.2f}%", *theirs["MZJ"]])
        rows.append([display[group], "MFSF", f"{ours['mfsf']:.2f}%", *theirs["MFSF"]])
    lines += _table(["Joints group", "metric", "ours", "thesis OpenPose", "thesis OpenPifPaf"], rows) + [""]

    lines += ["## Table 6.2: valid sequences of the pre-training set (>= 3 complete skeletons)", ""]
    rows = [[display[g], quality_pretrain["groups"][g]["valid"]["total"], quality_pretrain["num_sequences"],
             thesis.TABLE_6_2[g], thesis.TABLE_6_2_TOTAL] for g in groups]
    lines += _table(["Joints group", "ours valid", "ours of", "thesis valid", "thesis of"], rows) + [""]

    lines += ["## Table 6.3: pre-training (test split)", ""]
    rows = []
    for g in groups:
        ours = report["table_6_3"][g]
        rows.append([display[g], ours["top1"], ours["top5"], ours["num_samples"], ours["split"],
                     f"{ours['best_epoch']}/{ours['epochs']}", *thesis.TABLE_6_3[g]])
    lines += _table(["Joints group", "Top1 %", "Top5 %", "N", "split", "best epoch", "thesis Top1 %", "thesis Top5 %"],
                    rows) + [""]

    quality_hrc = report["quality_hrc"]
    lines += [f"## Table 6.4: valid sequences of the collaborative set ({quality_hrc['num_sequences']} recorded)", ""]
    rows = []
    for g in groups:
        valid = quality_hrc["groups"][g]["valid"]
        rows.append([display[g], valid.get("train", 0), valid.get("val", 0), valid["total"], *thesis.TABLE_6_4[g]])
    lines += _table(["Joints group", "Training", "Validation", "Total", "thesis Training", "thesis Validation",
                     "thesis Total"], rows) + [""]

    lines += ["## Table 6.5: fine-tuning hyper-parameters", "",
              "Ours are the preset's (sized for its time budget); the thesis's were tuned per network.", ""]
    rows = []
    for g in groups:
        ours, theirs = report["table_6_5"][g], thesis.TABLE_6_5[g]
        rows.append([display[g], ours["lr"], ours["step"], ours["momentum"], ours["batch_size"],
                     " ".join(ours["learnable"]) if isinstance(ours["learnable"], list) else ours["learnable"],
                     f"{ours['epoch']}/{ours['epochs']}",
                     theirs["lr"], theirs["step"], theirs["batch_size"], " ".join(theirs["learnable"]), theirs["epoch"]])
    lines += _table(["Model", "lr", "step", "m", "bs", "learnable blocks", "best epoch", "thesis lr", "thesis step",
                     "thesis bs", "thesis learnable", "thesis epoch"], rows) + [""]

    lines += fusion_search.report_markdown(report["fusion"], heading_level=2,
                                           confusion={k: {"csv": f"fusion/{v['csv']}",
                                                          "png": f"fusion/{v['png']}" if v["png"] else None}
                                                      for k, v in report["fusion"]["confusion"].items()})
    if "partial" in report:
        from experiments import partial

        lines += partial.report_markdown(report["partial"], heading_level=2)
    lines += ["## Wall time per step", ""]
    lines += _table(["step", "seconds"], [[name, f"{value:.1f}"] for name, value in seconds.items()])
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.reproduce", description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="quick", help="smoke, quick, full, or a preset YAML path (default: quick)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: results/reproduce_<preset>)")
    parser.add_argument("--resume", action="store_true", help="keep the finished steps of an earlier run in --out")
    args = parser.parse_args(argv)
    try:
        config, preset_path = load_preset(args.preset)
        out = args.out or Path("results") / f"reproduce_{config.preset}"
        report = run(config, preset_path, out, resume=args.resume)
    except (ConfigError, ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print("\n".join(report_markdown(report)))
    print(f"\nwrote {out / 'report.md'} and {out / 'report.json'}")
    return 0


if __name__ == "__main__":
    from experiments import cli

    raise SystemExit(cli.run(main))
