"""jaxshift: Shift-GCN in pure JAX for skeleton-based action and gesture recognition in human-robot
collaboration.

The public API, importable from here (each name lives in the module in brackets; ``docs/api.md``
lists their signatures):

- the model [model]: ``ModelConfig``, ``init``, ``apply``; original checkpoints [state_dict]:
  ``from_original_state_dict``, ``to_original_state_dict``; fast evaluation [inference]: ``predict``;
- data [skeleton, dataset, preprocess]: ``get_layout``, ``input_stream``, ``open_dataset``,
  ``PreprocessConfig`` (the steps themselves: ``jaxshift.preprocess.preprocess``);
- training [train_config, train]: ``TrainConfig``, ``load_train_config``, ``fit``; checkpoints [checkpoint]:
  ``load_checkpoint``, ``save_checkpoint``;
- evaluation and fusion [evaluate, scoring, fusion, hand_rule]: ``Scores``, ``score_checkpoint``, ``compute_metrics``,
  ``load_scores``, ``save_scores``, ``fuse``, ``grid_search``, ``hand_rule_fuse``;
- live recognition [stream, realtime]: ``Frame``, ``RecognitionConfig``, ``Recogniser``,
  ``EnsembleDecider``; opt-in CPU tuning [tuning]: ``configure``.

Names are resolved on first use, so ``import jaxshift`` itself imports neither JAX nor the modules.
"""

from __future__ import annotations

import importlib
from typing import Any

# public name -> (module, name in that module)
_EXPORTS: dict[str, tuple[str, str]] = {
    "ModelConfig": ("model", "ModelConfig"),
    "init": ("model", "init"),
    "apply": ("model", "apply"),
    "from_original_state_dict": ("state_dict", "from_original_state_dict"),
    "to_original_state_dict": ("state_dict", "to_original_state_dict"),
    "predict": ("inference", "apply"),
    "get_layout": ("skeleton", "get_layout"),
    "input_stream": ("skeleton", "input_stream"),
    "open_dataset": ("dataset", "open_dataset"),
    "PreprocessConfig": ("preprocess", "PreprocessConfig"),
    "TrainConfig": ("train_config", "TrainConfig"),
    "load_train_config": ("train_config", "load_train_config"),
    "fit": ("train", "fit"),
    "load_checkpoint": ("checkpoint", "load"),
    "save_checkpoint": ("checkpoint", "save"),
    "Scores": ("evaluate", "Scores"),
    "score_checkpoint": ("scoring", "score_checkpoint"),
    "compute_metrics": ("evaluate", "compute_metrics"),
    "load_scores": ("evaluate", "load_scores"),
    "save_scores": ("evaluate", "save_scores"),
    "fuse": ("fusion", "fuse"),
    "grid_search": ("fusion", "grid_search"),
    "hand_rule_fuse": ("hand_rule", "hand_rule_fuse"),
    "Frame": ("stream", "Frame"),
    "RecognitionConfig": ("stream", "RecognitionConfig"),
    "Recogniser": ("stream", "Recogniser"),
    "EnsembleDecider": ("realtime", "EnsembleDecider"),
    "configure": ("tuning", "configure"),
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    try:
        module, attribute = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'jaxshift' has no attribute '{name}'") from None
    return getattr(importlib.import_module(f"jaxshift.{module}"), attribute)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


def exported() -> dict[str, tuple[str, str]]:
    """The public names and where each lives: ``{name: (module, attribute)}``."""
    return dict(_EXPORTS)
