"""The action vocabularies: the 18 collaborative classes and 50 NTU-like everyday actions.

An :class:`Action` is a name, its variants (different ways people perform it) and a build
function ``build(m: Motion, variant: str)`` that writes angle trajectories with the verbs of
:mod:`data_tools.synthetic.motion`. To add an action, write such a function and append an
``Action`` to a vocabulary (or build your own tuple and pass it to the generator).

Structure built in on purpose (the thesis's observations, Section 5.1 and 6.6):

- OK, STOP and POINT share one arm movement (``raise_hand_front``): only the fingers differ.
- WALK and REST have the same relaxed hands with a little arm sway: only the legs differ.
- BACKWARD has three executions (push with one hand, push with two, flap the raised hand) and is
  confusable with STOP (same raised open hand), FORWARD (same pumping elbow) and HAND TO.
- One-hand actions use the subject's dominant hand (subject 3 of the collaborative set is left-handed).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from data_tools.synthetic.motion import (
    Motion, bend_down, bump, extend_arm, hand_to_face, hands_front_waist, idle_sway, raise_hand_front, ramp,
    walk,
)


@dataclass(frozen=True)
class Action:
    name: str
    build: Callable[[Motion, str], None]
    variants: tuple[str, ...] = ("default",)


def _window(m: Motion, rise: tuple[float, float] = (0.08, 0.3), fall: tuple[float, float] = (0.75, 0.95)) -> np.ndarray:
    """A raise-hold-lower weight with edges jittered per recording."""
    shift = m.rng.normal(0.0, 0.03, size=2)
    return bump(m.u, (rise[0] + shift[0], rise[1] + shift[0]), (fall[0] + shift[1], min(fall[1] + shift[1], 1.0)))


# ---------------------------------------------------------------------------------------------
# The IAS-Lab collaborative classes (directions from the subject's point of view).


def _walk(m: Motion, variant: str) -> None:
    heading = {"across": float(m.rng.choice([-1.0, 1.0])) * np.pi / 2, "towards": float(m.rng.choice([0.0, np.pi])),
               "diagonal": float(m.rng.choice([-1.0, 1.0])) * np.pi / 4}[variant]
    walk(m, ramp(m.u, 0.0, 0.1) * (1.0 - ramp(m.u, 0.9, 1.0)), heading=heading, speed=m.vary(0.6, 1.5),
         steps=m.vary(4.0, 5.0), arm_swing=0.08)


def _rest(m: Motion, variant: str) -> None:
    idle_sway(m, np.ones_like(m.u), arm_sway=0.08)
    if variant == "lean":
        side = str(m.rng.choice(["r", "l"]))
        m.side_pose(side, {"knee": 0.25, "hip_flex": 0.1}, ramp(m.u, 0.0, 0.3))
        m.pose({"spine_lateral": 0.06 if side == "l" else -0.06}, ramp(m.u, 0.0, 0.3))


def _pick(m: Motion, variant: str) -> None:
    down = bump(m.u, (0.1, 0.4), (0.55, 0.8))
    bend_down(m, down, depth=0.45 if variant == "bend" else 0.2, knees=0.15 if variant == "bend" else 0.45)
    m.side_pose(m.dom, {"shoulder_flex": 0.7, "shoulder_abd": 0.05, "elbow": 0.3, "wrist_flex": 0.3}, down)
    m.hand(m.dom, "open", ramp(m.u, 0.1, 0.35))
    m.hand(m.dom, "grasp", ramp(m.u, 0.42, 0.52))
    lifted = ramp(m.u, 0.6, 0.85)
    m.side_pose(m.dom, {"shoulder_flex": 0.45, "elbow": 1.5, "wrist_flex": 0.0}, lifted)


def _place(m: Motion, variant: str) -> None:
    m.side_pose(m.dom, {"shoulder_flex": 0.45, "elbow": 1.5}, 1.0 - ramp(m.u, 0.1, 0.35))
    m.hand(m.dom, "grasp")
    down = bump(m.u, (0.15, 0.45), (0.6, 0.85))
    bend_down(m, down, depth=0.45 if variant == "bend" else 0.2, knees=0.15 if variant == "bend" else 0.45)
    m.side_pose(m.dom, {"shoulder_flex": 0.7, "shoulder_abd": 0.05, "elbow": 0.3, "wrist_flex": 0.3}, down)
    m.hand(m.dom, "open", ramp(m.u, 0.48, 0.58))
    m.hand(m.dom, "relaxed", ramp(m.u, 0.8, 0.95))


def _screw(m: Motion, variant: str) -> None:
    work = _window(m, (0.05, 0.25), (0.8, 0.97))
    hands_front_waist(m, work)
    m.hand(m.other, "grasp", work)
    m.hand(m.dom, "pinch" if variant == "fingers" else "fist", work)
    m.swing(f"{m.dom}_forearm_pron", 0.7, m.vary(5.0, 6.0), work)


def _insert(m: Motion, variant: str) -> None:
    work = _window(m, (0.05, 0.25), (0.8, 0.97))
    hands_front_waist(m, work)
    m.hand(m.other, "grasp", work)
    m.hand(m.dom, "pinch", work)
    # The dominant hand starts apart and closes on the other: horizontal adduction, then pushes.
    m.side_pose(m.dom, {"shoulder_abd": 0.5}, work * (1.0 - ramp(m.u, 0.3, 0.55)))
    pushes = 2.0 if variant == "push" else 1.0
    m.swing(f"{m.dom}_elbow", 0.25, pushes, work * ramp(m.u, 0.5, 0.6))


def _hammer(m: Motion, variant: str) -> None:
    work = _window(m, (0.05, 0.25), (0.8, 0.97))
    m.side_pose(m.other, {"shoulder_flex": 0.4, "shoulder_abd": -0.15, "elbow": 1.2}, work)
    m.hand(m.other, "pinch", work)
    m.side_pose(m.dom, {"shoulder_flex": 0.75, "shoulder_abd": 0.15, "elbow": 1.4}, work)
    m.hand(m.dom, "fist", work)
    m.swing(f"{m.dom}_elbow", 0.55, m.vary(4.0, 5.0), work)
    if variant == "wrist":
        m.swing(f"{m.dom}_wrist_dev", 0.4, 4.0, work)


def _hand_to(m: Motion, variant: str) -> None:
    give = _window(m, (0.15, 0.45), (0.8, 0.97))
    m.hand(m.dom, "grasp")
    extend_arm(m, m.dom, give, height=1.15)
    if variant == "two_hands":
        m.hand(m.other, "grasp")
        extend_arm(m, m.other, give, height=1.15)


def _require(m: Motion, variant: str) -> None:
    ask = _window(m, (0.15, 0.45), (0.8, 0.97))
    extend_arm(m, m.dom, ask, height=1.15)
    m.side_pose(m.dom, {"forearm_pron": -1.4, "wrist_flex": -0.2}, ask)
    m.hand(m.dom, "open", ask)
    if variant == "grab":
        m.swing(f"{m.dom}_index_mcp", 0.5, 3.0, ask)
        m.swing(f"{m.dom}_middle_mcp", 0.5, 3.0, ask)


def _stop(m: Motion, variant: str) -> None:
    hold = _window(m)
    raise_hand_front(m, m.dom, hold)
    m.side_pose(m.dom, {"forearm_pron": 1.45, "wrist_flex": -0.7}, hold)
    m.hand(m.dom, "open", hold)


def _ok(m: Motion, variant: str) -> None:
    hold = _window(m)
    raise_hand_front(m, m.dom, hold)
    m.side_pose(m.dom, {"forearm_pron": 0.1, "wrist_flex": 0.1}, hold)
    m.hand(m.dom, variant, hold)


def _point(m: Motion, variant: str) -> None:
    hold = _window(m)
    raise_hand_front(m, m.dom, hold)
    m.side_pose(m.dom, {"forearm_pron": 1.4, "wrist_flex": 0.9}, hold)
    m.hand(m.dom, "point", hold)


def _palm_forward(m: Motion, side: str, weight: np.ndarray) -> None:
    raise_hand_front(m, side, weight)
    m.side_pose(side, {"forearm_pron": 1.45, "wrist_flex": -0.7}, weight)
    m.hand(side, "open", weight)


def _backward(m: Motion, variant: str) -> None:
    hold = _window(m)
    sides = (m.dom, m.other) if variant == "push_two" else (m.dom,)
    for side in sides:
        _palm_forward(m, side, hold)
        if variant == "flap":
            m.swing(f"{side}_wrist_flex", 0.45, m.vary(4.0, 4.0), hold)
        else:
            m.swing(f"{side}_elbow", 0.4, m.vary(3.0, 3.0), hold, phase=0.0)
            m.swing(f"{side}_shoulder_flex", 0.15, 3.0, hold, phase=0.0)


def _forward(m: Motion, variant: str) -> None:
    hold = _window(m)
    sides = (m.dom, m.other) if variant == "beckon_two" else (m.dom,)
    for side in sides:
        m.side_pose(side, {"shoulder_flex": 0.9, "shoulder_abd": 0.2, "elbow": 1.2, "forearm_pron": -1.3}, hold)
        m.hand(side, "beckon" if variant == "fingers" else "open", hold)
        if variant == "fingers":
            for finger in ("index", "middle", "ring"):
                m.swing(f"{side}_{finger}_mcp", 0.6, 3.0, hold, phase=0.0)
        else:
            m.swing(f"{side}_elbow", 0.4, m.vary(3.0, 3.0), hold, phase=np.pi)
            m.swing(f"{side}_shoulder_flex", 0.15, 3.0, hold, phase=np.pi)


def _up(m: Motion, variant: str) -> None:
    hold = _window(m)
    if variant == "point_up":
        m.side_pose(m.dom, {"shoulder_flex": 1.2, "shoulder_abd": 0.3, "elbow": 1.7, "forearm_pron": 0.3}, hold)
        m.hand(m.dom, "point", hold)
        m.swing(f"{m.dom}_shoulder_flex", 0.15, 2.0, hold)
    else:
        m.side_pose(m.dom, {"shoulder_flex": 0.6, "shoulder_abd": 0.2, "elbow": 1.3, "forearm_pron": -1.4}, hold)
        m.hand(m.dom, "open", hold)
        m.swing(f"{m.dom}_elbow", 0.45, 3.0, hold)


def _down(m: Motion, variant: str) -> None:
    hold = _window(m)
    if variant == "point_down":
        m.side_pose(m.dom, {"shoulder_flex": 0.5, "shoulder_abd": 0.2, "elbow": 0.5, "forearm_pron": 1.4,
                            "wrist_flex": 0.6}, hold)
        m.hand(m.dom, "point", hold)
        m.swing(f"{m.dom}_shoulder_flex", 0.12, 2.0, hold)
    else:
        sides = (m.dom, m.other) if variant == "press_two" else (m.dom,)
        for side in sides:
            m.side_pose(side, {"shoulder_flex": 0.7, "shoulder_abd": 0.2, "elbow": 0.9, "forearm_pron": 1.5}, hold)
            m.hand(side, "open", hold)
            m.swing(f"{side}_elbow", 0.35, 3.0, hold, phase=0.0)


def _direction(toward: str) -> Callable[[Motion, str], None]:
    """LEFT / RIGHT: point with the arm on that side, or sweep the dominant hand that way."""

    def build(m: Motion, variant: str) -> None:
        hold = _window(m)
        if variant == "point_side":
            m.side_pose(toward, {"shoulder_abd": 1.35, "shoulder_flex": 0.2, "elbow": 0.15}, hold)
            m.hand(toward, "point", hold)
        else:
            # Horizontal abduction of the flexed dominant arm; positive moves it to its own side.
            outward = 1.0 if toward == m.dom else -1.0
            m.side_pose(m.dom, {"shoulder_flex": 1.25, "elbow": 0.6, "forearm_pron": -0.2}, hold)
            m.hand(m.dom, "open", hold)
            m.pose({f"{m.dom}_shoulder_abd": 0.25 * outward}, hold)
            m.swing(f"{m.dom}_shoulder_abd", 0.45, 3.0, hold)
            m.pose({f"{m.dom}_shoulder_abd": 0.2 * outward}, hold * ramp(m.u, 0.3, 0.7))

    return build


HRC_ACTIONS: tuple[Action, ...] = (
    Action("WALK", _walk, ("across", "towards", "diagonal")),
    Action("REST", _rest, ("still", "lean")),
    Action("PICK", _pick, ("bend", "squat")),
    Action("PLACE", _place, ("bend", "squat")),
    Action("SCREW", _screw, ("fingers", "fist")),
    Action("INSERT/JOIN", _insert, ("push", "join")),
    Action("HAMMER", _hammer, ("elbow", "wrist")),
    Action("HAND TO", _hand_to, ("one_hand", "two_hands")),
    Action("REQUIRE", _require, ("palm", "grab")),
    Action("STOP", _stop),
    Action("OK/CONFIRM", _ok, ("thumbs_up", "ok_ring")),
    Action("UP", _up, ("point_up", "lift")),
    Action("DOWN", _down, ("point_down", "press", "press_two")),
    Action("FORWARD", _forward, ("beckon_one", "beckon_two", "fingers")),
    Action("BACKWARD", _backward, ("push_one", "push_two", "flap")),
    Action("LEFT", _direction("l"), ("point_side", "sweep")),
    Action("RIGHT", _direction("r"), ("point_side", "sweep")),
    Action("POINT", _point),
)


# ---------------------------------------------------------------------------------------------
# 50 everyday single-person actions (the NTU RGB+D 60 classes 1-50 by name), built from the same
# primitives so that what a network learns on them transfers to the collaborative classes.


def _gesture(
    arm: dict[str, float] | None = None,
    *,
    hand: str = "relaxed",
    spot: str | None = None,
    both: bool = False,
    swing: tuple[tuple[str, float, float], ...] = (),
    centre: dict[str, float] | None = None,
    legs: dict[str, float] | None = None,
    other_arm: dict[str, float] | None = None,
    other_hand: str | None = None,
    window: tuple[tuple[float, float], tuple[float, float]] = ((0.1, 0.35), (0.7, 0.95)),
    lift: float = 0.0,
) -> Callable[[Motion, str], None]:
    """A generic raise-hold(-oscillate)-lower action: the compact way to define many classes.

    swing: (dof without side prefix or a centre DOF, amplitude, cycles); side DOFs swing on the
    dominant arm (and on the other too when ``both``)."""

    def build(m: Motion, variant: str) -> None:
        weight = _window(m, *window)
        arms = (m.dom, m.other) if both else (m.dom,)
        for side in arms:
            if spot is not None:
                hand_to_face(m, side, weight, spot=spot)
            if arm:
                m.side_pose(side, arm, weight)
            m.hand(side, hand, weight)
        if other_arm:
            m.side_pose(m.other, other_arm, weight)
        if other_hand:
            m.hand(m.other, other_hand, weight)
        if centre:
            m.pose(centre, weight)
        if legs:
            m.side_pose(m.dom, legs, weight)
        phase = float(m.rng.uniform(0.0, 2.0 * np.pi))
        for dof, amplitude, cycles in swing:
            if dof.startswith(("spine", "head", "root")):
                m.swing(dof, amplitude, cycles, weight)
            else:
                for index, side in enumerate(arms):
                    m.swing(f"{side}_{dof}", amplitude, cycles, weight, phase=phase + index * np.pi)
        if lift:
            m.lift += lift * np.clip(np.sin(2.0 * np.pi * 3.0 * m.u), 0.0, None) * weight

    return build


def _sit_down(m: Motion, variant: str) -> None:
    seated = ramp(m.u, 0.2, 0.7)
    for side in ("r", "l"):
        m.side_pose(side, {"hip_flex": 1.45, "knee": 1.5}, seated)
    m.pose({"spine_flex": 0.5}, bump(m.u, (0.2, 0.45), (0.5, 0.75)))
    m.root[:, 1] -= 0.3 * seated


def _stand_up(m: Motion, variant: str) -> None:
    seated = 1.0 - ramp(m.u, 0.3, 0.8)
    for side in ("r", "l"):
        m.side_pose(side, {"hip_flex": 1.45, "knee": 1.5}, seated)
    m.pose({"spine_flex": 0.5}, bump(m.u, (0.25, 0.45), (0.55, 0.8)))
    m.root[:, 1] -= 0.3 * seated


def _pick_up(m: Motion, variant: str) -> None:
    down = bump(m.u, (0.15, 0.45), (0.55, 0.85))
    bend_down(m, down, depth=0.8, knees=0.5)
    for side in (m.dom, m.other):
        m.side_pose(side, {"shoulder_flex": 0.8, "elbow": 0.3}, down)
    m.hand(m.dom, "grasp", ramp(m.u, 0.45, 0.55))


def _throw(m: Motion, variant: str) -> None:
    m.side_pose(m.dom, {"shoulder_flex": 2.3, "shoulder_abd": 0.6, "elbow": 1.6}, bump(m.u, (0.1, 0.4), (0.45, 0.55)))
    m.side_pose(m.dom, {"shoulder_flex": 1.2, "elbow": 0.2}, bump(m.u, (0.45, 0.55), (0.7, 0.9)))
    m.hand(m.dom, "grasp", 1.0 - ramp(m.u, 0.5, 0.55))
    m.hand(m.dom, "open", ramp(m.u, 0.5, 0.55))
    m.pose({"spine_twist": 0.3 if m.dom == "r" else -0.3}, bump(m.u, (0.1, 0.4), (0.45, 0.6)))


def _drop(m: Motion, variant: str) -> None:
    held = bump(m.u, (0.05, 0.3), (0.5, 0.75))
    m.side_pose(m.dom, {"shoulder_flex": 0.7, "elbow": 1.0}, held)
    m.hand(m.dom, "grasp", 1.0 - ramp(m.u, 0.45, 0.5))
    m.hand(m.dom, "open", ramp(m.u, 0.45, 0.5) * held)


def _hopping(m: Motion, variant: str) -> None:
    weight = _window(m)
    m.side_pose(m.other, {"hip_flex": 0.5, "knee": 1.3}, weight)
    m.lift += 0.12 * np.clip(np.sin(2.0 * np.pi * 4.0 * m.u), 0.0, None) * weight


def _jump_up(m: Motion, variant: str) -> None:
    crouch = bump(m.u, (0.2, 0.35), (0.4, 0.45)) + bump(m.u, (0.55, 0.6), (0.65, 0.8))
    for side in ("r", "l"):
        m.side_pose(side, {"hip_flex": 0.6, "knee": 1.1}, crouch)
        m.side_pose(side, {"shoulder_flex": 1.2}, bump(m.u, (0.4, 0.45), (0.55, 0.65)))
    m.lift += 0.3 * bump(m.u, (0.42, 0.48), (0.5, 0.56))


def _staggering(m: Motion, variant: str) -> None:
    walk(m, np.ones_like(m.u), heading=float(m.rng.uniform(-np.pi, np.pi)), speed=0.4, steps=3.0, arm_swing=0.2)
    m.swing("spine_lateral", 0.2, 2.0)
    for side in ("r", "l"):
        m.side_pose(side, {"shoulder_abd": 0.5}, _window(m))


def _falling(m: Motion, variant: str) -> None:
    down = ramp(m.u, 0.3, 0.7)
    for side in ("r", "l"):
        m.side_pose(side, {"hip_flex": 1.6, "knee": 2.3, "shoulder_flex": 0.9, "elbow": 0.4}, down)
    m.pose({"spine_flex": 0.9}, down)


def _kicking(m: Motion, variant: str) -> None:
    m.side_pose(m.dom, {"hip_flex": 0.3, "knee": 1.2}, bump(m.u, (0.2, 0.4), (0.42, 0.5)))
    m.side_pose(m.dom, {"hip_flex": 1.2, "knee": 0.1}, bump(m.u, (0.42, 0.5), (0.55, 0.75)))


def _shoe(wear: bool) -> Callable[[Motion, str], None]:
    def build(m: Motion, variant: str) -> None:
        weight = _window(m)
        m.side_pose(m.other, {"hip_flex": 1.1, "knee": 1.4}, weight)
        bend_down(m, weight, depth=0.6, knees=0.2)
        for side in (m.dom, m.other):
            m.side_pose(side, {"shoulder_flex": 0.8, "elbow": 0.5}, weight)
            m.hand(side, "pinch", weight)
        m.swing(f"{m.dom}_elbow", 0.3 if wear else 0.5, 2.0 if wear else 1.0, weight)

    return build


def _jacket(wear: bool) -> Callable[[Motion, str], None]:
    def build(m: Motion, variant: str) -> None:
        first = bump(m.u, (0.1, 0.3), (0.45, 0.55))
        second = bump(m.u, (0.45, 0.6), (0.8, 0.95))
        sides = (m.dom, m.other) if wear else (m.other, m.dom)
        m.side_pose(sides[0], {"shoulder_flex": -0.3, "shoulder_abd": 0.6, "elbow": 0.8}, first)
        m.side_pose(sides[1], {"shoulder_flex": -0.3, "shoulder_abd": 0.6, "elbow": 0.8}, second)
        m.side_pose(sides[1], {"shoulder_flex": 0.6, "elbow": 1.8}, first)
        m.side_pose(sides[0], {"shoulder_flex": 0.6, "elbow": 1.8}, second)
        m.hand(m.dom, "grasp", bump(m.u, (0.1, 0.2), (0.85, 0.95)))
        m.pose({"spine_twist": 0.25}, first - second)

    return build


PRETRAIN_ACTIONS: tuple[Action, ...] = (
    Action("drink water", _gesture(spot="mouth", hand="grasp", centre={"head_nod": -0.25})),
    Action("eat meal", _gesture(spot="mouth", hand="pinch", swing=(("elbow", 0.45, 3.0),),
                                other_arm={"shoulder_flex": 0.35, "elbow": 1.3}, other_hand="grasp")),
    Action("brush teeth", _gesture(spot="mouth", hand="fist", swing=(("shoulder_abd", 0.12, 8.0),))),
    Action("brush hair", _gesture(spot="head_top", hand="fist", swing=(("shoulder_rot", 0.35, 4.0),))),
    Action("drop", _drop),
    Action("pick up", _pick_up),
    Action("throw", _throw),
    Action("sit down", _sit_down),
    Action("stand up", _stand_up),
    Action("clapping", _gesture({"shoulder_flex": 0.9, "elbow": 1.2, "shoulder_abd": -0.1}, hand="open", both=True,
                                swing=(("shoulder_abd", 0.3, 5.0),))),
    Action("reading", _gesture({"shoulder_flex": 0.5, "shoulder_abd": -0.1, "elbow": 1.7}, hand="grasp", both=True,
                               centre={"head_nod": 0.45})),
    Action("writing", _gesture({"shoulder_flex": 0.45, "elbow": 1.5, "wrist_flex": 0.3}, hand="pinch",
                               other_arm={"shoulder_flex": 0.4, "elbow": 1.6}, other_hand="open",
                               swing=(("wrist_dev", 0.2, 6.0),), centre={"head_nod": 0.5, "spine_flex": 0.15})),
    Action("tear up paper", _gesture({"shoulder_flex": 0.6, "elbow": 1.5}, hand="pinch", both=True,
                                     swing=(("forearm_pron", 0.6, 2.0),))),
    Action("wear jacket", _jacket(True)),
    Action("take off jacket", _jacket(False)),
    Action("wear a shoe", _shoe(True)),
    Action("take off a shoe", _shoe(False)),
    Action("wear on glasses", _gesture(spot="forehead", hand="pinch", both=True,
                                       window=((0.1, 0.3), (0.5, 0.7)), centre={"head_nod": -0.1})),
    Action("take off glasses", _gesture(spot="forehead", hand="pinch", both=True,
                                        window=((0.3, 0.5), (0.75, 0.95)), centre={"head_nod": 0.1})),
    Action("put on a hat", _gesture(spot="head_top", hand="grasp", both=True, window=((0.1, 0.35), (0.55, 0.7)))),
    Action("take off a hat", _gesture(spot="head_top", hand="grasp", both=True, window=((0.3, 0.45), (0.7, 0.95)))),
    Action("cheer up", _gesture({"shoulder_flex": 2.5, "shoulder_abd": 0.5, "elbow": 0.3}, hand="fist", both=True,
                                swing=(("shoulder_flex", 0.2, 3.0),))),
    Action("hand waving", _gesture({"shoulder_abd": 1.3, "shoulder_flex": 0.4, "elbow": 1.5, "forearm_pron": 1.2},
                                   hand="open", swing=(("shoulder_rot", 0.45, 4.0),))),
    Action("kicking something", _kicking),
    Action("reach into pocket", _gesture({"shoulder_flex": -0.25, "shoulder_abd": 0.2, "elbow": 0.6,
                                          "wrist_flex": 0.6}, hand="pinch")),
    Action("hopping", _hopping),
    Action("jump up", _jump_up),
    Action("make a phone call", _gesture(spot="ear", hand="grasp", centre={"spine_lateral": 0.1})),
    Action("playing with phone", _gesture({"shoulder_flex": 0.35, "elbow": 1.6, "shoulder_abd": -0.15}, hand="grasp",
                                          both=True, swing=(("thumb_mcp", 0.4, 6.0),), centre={"head_nod": 0.5})),
    Action("typing on keyboard", _gesture({"shoulder_flex": 0.35, "elbow": 1.4, "forearm_pron": 1.4},
                                          hand="relaxed", both=True,
                                          swing=(("index_mcp", 0.4, 8.0), ("middle_mcp", 0.4, 7.0)),
                                          centre={"head_nod": 0.3})),
    Action("pointing to something", _gesture({"shoulder_flex": 1.45, "shoulder_abd": 0.2, "elbow": 0.15,
                                              "forearm_pron": 1.4}, hand="point")),
    Action("taking a selfie", _gesture({"shoulder_flex": 1.6, "shoulder_abd": 0.4, "elbow": 0.4}, hand="grasp",
                                       centre={"head_turn": 0.2})),
    Action("check time", _gesture(hand="relaxed", other_arm={"shoulder_flex": 0.5, "elbow": 1.8,
                                                             "forearm_pron": 1.3}, centre={"head_nod": 0.4})),
    Action("rub two hands", _gesture({"shoulder_flex": 0.5, "elbow": 1.5, "shoulder_abd": -0.3}, hand="open",
                                     both=True, swing=(("forearm_pron", 0.3, 5.0),))),
    Action("nod head/bow", _gesture(centre={"spine_flex": 0.6, "head_nod": 0.3}, window=((0.2, 0.4), (0.5, 0.75)))),
    Action("shake head", _gesture(swing=(("head_turn", 0.5, 3.0),))),
    Action("wipe face", _gesture(spot="mouth", hand="open", both=True, swing=(("elbow", 0.3, 3.0),))),
    Action("salute", _gesture(spot="forehead", hand="open", window=((0.15, 0.35), (0.7, 0.9)))),
    Action("put palms together", _gesture({"shoulder_flex": 0.5, "shoulder_abd": -0.35, "elbow": 1.9}, hand="open",
                                          both=True)),
    Action("cross hands in front", _gesture({"shoulder_flex": 1.3, "shoulder_abd": -0.65, "elbow": 0.7},
                                            hand="open", both=True)),
    Action("sneeze/cough", _gesture(spot="mouth", hand="fist", centre={"spine_flex": 0.35, "head_nod": 0.3},
                                    window=((0.3, 0.4), (0.55, 0.75)))),
    Action("staggering", _staggering),
    Action("falling", _falling),
    Action("touch head", _gesture(spot="forehead", hand="open", centre={"head_nod": 0.2})),
    Action("touch chest", _gesture(spot="chest", hand="open", centre={"spine_flex": 0.25})),
    Action("touch back", _gesture({"shoulder_flex": -0.7, "shoulder_abd": 0.3, "elbow": 1.6}, hand="open",
                                  centre={"spine_flex": -0.15})),
    Action("touch neck", _gesture(spot="neck", hand="open", centre={"head_nod": -0.1})),
    Action("nausea/vomiting", _gesture(spot="mouth", hand="open", other_arm={"shoulder_flex": 0.2, "elbow": 1.5},
                                       centre={"spine_flex": 0.7, "head_nod": 0.2})),
    Action("use a fan", _gesture({"shoulder_flex": 0.7, "shoulder_abd": 0.2, "elbow": 2.0}, hand="open",
                                 swing=(("wrist_flex", 0.6, 6.0),))),
    Action("punching", _gesture({"shoulder_flex": 1.3, "elbow": 1.0}, hand="fist", both=True,
                                swing=(("elbow", 0.8, 3.0),))),
)
