"""The numbers of the thesis's Chapter 6 tables, transcribed from ``design/thesis.txt``, so reports
can print ours next to them. Percentages as in the thesis; network keys are the joint-group names of data_tools
(wholebody, body, hands, left_hand, right_hand)."""

from __future__ import annotations

NETWORKS: tuple[str, ...] = ("wholebody", "body", "hands", "left_hand", "right_hand")
DISPLAY: dict[str, str] = {
    "wholebody": "wholebody",
    "body": "body",
    "hands": "hands",
    "left_hand": "left hand",
    "right_hand": "right hand",
}

# Table 6.1: OpenPose vs OpenPifPaf skeleton estimation on NTU RGB+D, per joint group:
# (metric, OpenPose, OpenPifPaf); MSPS only for the whole body.
TABLE_6_1: dict[str, list[tuple[str, str, str]]] = {
    "wholebody": [("MSPS", "85.51", "77.69"), ("MZJ", "23.75%", "22.15%"), ("MFSF", "1.46%", "5.025%")],
    "body": [("MZJ", "2.73%", "4.2%"), ("MFSF", "32.95%", "22.79%")],
    "hands": [("MZJ", "21.07%", "17.94%"), ("MFSF", "2.26%", "8.89%")],
    "left_hand": [("MZJ", "11.44%", "9.55%"), ("MFSF", "8.87%", "25.73%")],
    "right_hand": [("MZJ", "11.27%", "9.52%"), ("MFSF", "11.09%", "27.37%")],
}

# Table 6.2: valid sequences (>= 3 complete skeletons) extracted by OpenPifPaf from NTU (of 47400).
TABLE_6_2: dict[str, int] = {"wholebody": 9280, "body": 17817, "hands": 12320, "left_hand": 21689, "right_hand": 22433}
TABLE_6_2_TOTAL = 47400

# Table 6.3: pre-training on NTU (50 classes), test split: (Top1 %, Top5 %).
TABLE_6_3: dict[str, tuple[float, float]] = {
    "wholebody": (59.44, 81.34),
    "body": (90.40, 97.68),
    "hands": (36.25, 67.63),
    "left_hand": (21.12, 49.38),
    "right_hand": (31.90, 62.68),
}

# Table 6.4: valid sequences of the IAS-Lab Collaborative HAR dataset: (training, validation, total).
TABLE_6_4: dict[str, tuple[int, int, int]] = {
    "wholebody": (183, 51, 234),
    "body": (449, 90, 539),
    "hands": (184, 51, 235),
    "left_hand": (328, 69, 397),
    "right_hand": (301, 69, 370),
}
TABLE_6_4_TOTAL = 540

# Table 6.5: transfer-learning hyper-parameters: lr, step, momentum, batch size, learnable blocks, best epoch.
TABLE_6_5: dict[str, dict[str, object]] = {
    "wholebody": {"lr": 0.1, "step": [], "momentum": 0.9, "batch_size": 24, "learnable": ["l7", "l8", "l9", "l10"], "epoch": 7},
    "body": {"lr": 0.1, "step": [30], "momentum": 0.9, "batch_size": 12, "learnable": ["l9", "l10"], "epoch": 47},
    "hands": {"lr": 0.1, "step": [30, 50, 70], "momentum": 0.9, "batch_size": 12, "learnable": ["l8", "l9", "l10"], "epoch": 76},
    "left_hand": {"lr": 0.1, "step": [], "momentum": 0.9, "batch_size": 12, "learnable": ["l6", "l7", "l8", "l9", "l10"], "epoch": 12},
    "right_hand": {"lr": 0.1, "step": [], "momentum": 0.9, "batch_size": 24, "learnable": ["l6", "l7", "l8", "l9", "l10"], "epoch": 14},
}

# Table 6.6: fine-tuned single networks on the validation subject: (Top1 %, Top3 %).
TABLE_6_6: dict[str, tuple[float, float]] = {
    "wholebody": (44.00, 54.00),
    "body": (62.22, 86.67),
    "hands": (50.00, 64.00),
    "left_hand": (59.42, 73.91),
    "right_hand": (59.42, 71.01),
}

# Table 6.7: on the intersection of valid body and hands validation samples: (Top1 %, Top3 %).
TABLE_6_7: dict[str, tuple[float, float]] = {
    "body": (56.00, 84.00),
    "hands": (50.00, 64.00),
    "body+hands": (68.00, 90.00),
}
BODY_HANDS_WEIGHTS = (0.5, 0.5)

# Table 6.8: single networks as in Table 6.6, both ensembles: (Top1 %, Top3 %).
TABLE_6_8: dict[str, tuple[float, float]] = dict(TABLE_6_6) | {
    "body+hands": (68.00, 90.00),
    "body+left+right": (76.54, 87.65),
}
# Algorithm 1's weights: body+left, body+right, all three (body, left, right).
ALGORITHM_1_WEIGHTS = {"body_left": (0.6, 0.4), "body_right": (0.5, 0.5), "body_left_right": (0.358, 0.284, 0.358)}
