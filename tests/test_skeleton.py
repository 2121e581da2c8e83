import numpy as np
import pytest

from jaxshift.skeleton import JOINT_GROUPS, LAYOUTS, Layout, get_layout


def test_layout_sizes():
    sizes = {name: layout.num_joints for name, layout in LAYOUTS.items()}
    assert sizes == {
        "body": 15, "hand": 12, "left_hand": 12, "right_hand": 12, "hands": 24,
        "wholebody": 39, "ntu": 25, "kinect_v1": 20,
    }


def test_wholebody_groups_match_their_layouts():
    wholebody = get_layout("wholebody")
    for group in JOINT_GROUPS:
        indices = wholebody.groups[group]
        assert [wholebody.joint_names[i] for i in indices] == list(get_layout(group).joint_names)


def test_hand_roots_join_the_body_wrists():
    wholebody = get_layout("wholebody")
    parents = wholebody.parents()
    assert parents[wholebody.index("left_hand_wrist")] == wholebody.index("left_wrist")
    assert parents[wholebody.index("right_hand_wrist")] == wholebody.index("right_wrist")
    hands = get_layout("hands")
    assert hands.parents()[hands.index("right_hand_wrist")] == hands.index("left_hand_wrist")


def test_fingertips_hang_from_pip_where_dip_is_dropped():
    hand = get_layout("hand")
    parents = hand.parents()
    assert parents[hand.index("index_tip")] == hand.index("index_pip")
    assert parents[hand.index("middle_tip")] == hand.index("middle_pip")


def test_adjacency_is_symmetric_tree_with_self_loops():
    for layout in LAYOUTS.values():
        adjacency = layout.adjacency()
        assert np.array_equal(adjacency, adjacency.T)
        assert np.all(np.diag(adjacency) == 1)
        # A tree on V nodes has V - 1 edges.
        assert (adjacency.sum() - layout.num_joints) / 2 == layout.num_joints - 1


def test_invalid_layouts_are_refused():
    with pytest.raises(ValueError, match="child of exactly one bone"):
        Layout("broken", ("a", "b", "c"), ((1, 0),), root=0)
    with pytest.raises(ValueError, match="cycle"):
        Layout("cyclic", ("a", "b", "c"), ((1, 2), (2, 1)), root=0)


def test_unknown_layout_names_the_known_ones():
    with pytest.raises(KeyError, match="known layouts: body"):
        get_layout("torso")
