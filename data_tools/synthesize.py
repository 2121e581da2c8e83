"""Write a synthetic skeleton dataset: ``python -m data_tools.synthesize CONFIG.yaml [--out DIR]``.

The config is a :class:`data_tools.synthetic.SynthConfig` in YAML (see data_tools/configs/synth_*.yaml
and docs/synthetic.md). The output is ``DIR/<name>_wholebody.h5`` (default DIR: data/synthetic) in
the jaxshift dataset schema: raw camera-frame wholebody sequences with missing joints, which
``python -m data_tools.build`` turns into the joint-group training sets. Same config and seed, same bytes.

From Python: ``synthesize(load_yaml(SynthConfig, path), "data/synthetic")``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_tools.synthetic.generator import Recording, SynthConfig, dataset_info, num_recordings, recordings, splits
from data_tools.synthetic.sensor import project, render_depth
from jaxshift.config import ConfigError, load_yaml, parse_overrides
from jaxshift.dataset import write_dataset
from jaxshift.files import atomic_write
from jaxshift.progress import Progress

DEFAULT_OUT = Path("data/synthetic")


@dataclass(frozen=True)
class SynthesisResult:
    path: Path
    rgbd_path: Path | None
    num_sequences: int
    num_classes: int
    frames: tuple[int, int, float]  # min, max, mean frames per sequence
    seconds: float


def synthesize(config: SynthConfig, out_dir: str | Path = DEFAULT_OUT, *, show_progress: bool = True) -> SynthesisResult:
    """Generate the dataset of ``config`` and write it under ``out_dir``; returns what was written."""
    start = time.perf_counter()
    out_dir = Path(out_dir)
    sequences = []
    rgbd = []
    with Progress(num_recordings(config), f"synthesize {config.stem}", unit="seq", enabled=show_progress) as bar:
        for recording in recordings(config):
            sequences.append(recording.sequence)
            if len(rgbd) < config.rgbd_sequences:
                rgbd.append(recording)
            bar.update()
    info = dataset_info(config)
    path = write_dataset(out_dir / f"{config.stem}_wholebody.h5", sequences, info, splits(config, sequences))
    rgbd_path = _write_rgbd(out_dir / f"{config.stem}_rgbd.npz", rgbd, config) if rgbd else None
    frames = np.array([s.num_frames for s in sequences])
    return SynthesisResult(path, rgbd_path, len(sequences), len(info.class_names),
                           (int(frames.min()), int(frames.max()), float(frames.mean())), time.perf_counter() - start)


def _write_rgbd(path: Path, rgbd: list[Recording], config: SynthConfig) -> Path:
    """2D keypoints, depth images (uint16 mm) and the true 3D joints of a few recordings, for
    exercising depth lifting (data_tools.lift) end to end. Arrays are concatenated over frames;
    ``offsets`` delimits the recordings as in the dataset schema."""
    camera = config.camera
    keypoints, depth, truth, ids, offsets = [], [], [], [], [0]
    for index, recording in enumerate(rgbd):
        rng = np.random.default_rng([config.seed, 77, index])
        keypoints.append(project(recording.sequence.joints[:, 0].astype(np.float64), camera).astype(np.float32))
        depth += [render_depth(frame, camera, rng, wall=recording.wall) for frame in recording.joints_true]
        truth.append(recording.joints_true.astype(np.float32))
        ids.append(recording.sequence.sample_id)
        offsets.append(offsets[-1] + recording.sequence.num_frames)
    with atomic_write(path) as partial, open(partial, "wb") as handle:
        np.savez_compressed(
            handle, sample_id=np.array(ids), offsets=np.array(offsets, dtype=np.int64),
            keypoints_2d=np.concatenate(keypoints), depth=np.stack(depth), joints_true=np.concatenate(truth),
            intrinsics=np.array([camera.fx, camera.fy, camera.cx, camera.cy]), depth_scale=np.array(0.001),
        )
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_tools.synthesize",
        description="Write a synthetic wholebody skeleton dataset (docs/synthetic.md).",
    )
    parser.add_argument("config", type=Path, help="SynthConfig YAML, e.g. data_tools/configs/synth_hrc.yaml")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    parser.add_argument("--seed", type=int, default=None, help="override the config's seed")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config field, e.g. --set takes_per_class=6 (repeatable)")
    args = parser.parse_args(argv)
    try:
        overrides = parse_overrides(args.set)
        if args.seed is not None:
            overrides["seed"] = args.seed
        config = load_yaml(SynthConfig, args.config, overrides)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    result = synthesize(config, args.out)
    low, high, mean = result.frames
    print(f"wrote {result.path}: {result.num_sequences} sequences, {result.num_classes} classes, "
          f"{config.subjects} subjects, {len(config.camera.views_deg)} view(s), frames {low}-{high} "
          f"(mean {mean:.1f}) at ~{config.camera.fps:g} FPS, seed {config.seed}, {result.seconds:.1f}s")
    if result.rgbd_path is not None:
        print(f"wrote {result.rgbd_path}: 2D keypoints + depth images of {config.rgbd_sequences} sequences")
    print(f"quality report: python -m data_tools.stats {result.path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
