"""The built-in synthetic HRC skeleton world (see docs/synthetic.md).

A kinematic human (``kinematics``) with per-subject bone lengths, handedness and style
(``subjects``) performs actions written as angle trajectories (``motion``, ``actions``); a
simulated RGB-D sensor (``sensor``) records it with OpenPose-like noise and missing joints;
``generator`` turns a :class:`SynthConfig` into the recordings of a dataset.
"""

from data_tools.synthetic.actions import HRC_ACTIONS, PRETRAIN_ACTIONS, Action
from data_tools.synthetic.generator import SynthConfig, WORLDS, dataset_info, recordings, splits, takes
from data_tools.synthetic.sensor import CameraConfig, MissingConfig, NoiseConfig

__all__ = [
    "Action", "CameraConfig", "HRC_ACTIONS", "MissingConfig", "NoiseConfig", "PRETRAIN_ACTIONS", "SynthConfig",
    "WORLDS", "dataset_info", "recordings", "splits", "takes",
]
