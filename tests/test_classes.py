"""The one table of classes: consistent ids, names and sizes, and the users that read it."""

import numpy as np
import pytest

from simvis import classes
from simvis.classes import CLASS_IDS, CLASS_NAMES, CLASSES, class_index, vehicle_mix


def test_labels_index_names():
    assert CLASS_NAMES == ("car", "truck", "motorcycle")
    for c in CLASSES:
        assert CLASS_NAMES[c.label] == c.name and CLASS_IDS[c.name] == c.label
        for lo, hi in c.size_range:
            assert 0 < lo <= hi


def test_sizes_are_the_historic_values():
    # the values simvis used before the table existed; results depend on them
    assert classes.TRUCK_SIZE == (12.0, 2.5, 3.8)
    assert classes.MOTORCYCLE_SIZE == (2.2, 0.8, 1.5)
    assert classes.CAR_SIZE_RANGE == ((4.2, 5.0), (1.8, 2.0), (1.4, 1.7))
    assert classes.CLASS_SHARES == {"car": 0.75, "truck": 0.15, "motorcycle": 0.10}


def test_vehicle_mix_matches_the_envs_format():
    assert vehicle_mix() == {
        "car": {"share": 0.75, "length": [4.2, 5.0], "width": [1.8, 2.0], "height": [1.4, 1.7]},
        "truck": {"share": 0.15, "length": 12.0, "width": 2.5, "height": 3.8},
        "motorcycle": {"share": 0.10, "length": 2.2, "width": 0.8, "height": 1.5},
    }
    m = vehicle_mix()
    m["car"]["share"] = 0.0
    assert vehicle_mix()["car"]["share"] == 0.75  # fresh each call


def test_class_index_and_error():
    np.testing.assert_array_equal(class_index(["car", "motorcycle", "truck"]), [0, 2, 1])
    assert class_index([]).shape == (0,)
    with pytest.raises(ValueError, match=r"classes\[1\] = 'Van'"):
        class_index(["car", "Van"])


def test_users_share_the_table():
    from simvis import lidar_dataset, plot, scenes

    assert lidar_dataset.CLASS_NAMES is CLASS_NAMES and plot.CLASS_NAMES is CLASS_NAMES
    rng = np.random.default_rng(0)
    boxes, cls = scenes.random_highway_scene(rng, 60, with_classes=True)
    for b, k in zip(boxes, cls):
        (l0, l1), (w0, w1), (h0, h1) = CLASSES[k].size_range
        assert l0 <= b[3] <= l1 and w0 <= b[4] <= w1 and h0 <= b[5] <= h1


def test_the_scenario_van_has_its_sizes_here_and_changes_no_label_class():
    """The van the scenarios place is sized in simvis.classes; the label classes, ids, shares and the mix are the
    historic ones (above) and know no van."""
    from envs.scenarios.left_turn import PARKED_SIZES, TURNER_SIZES

    assert classes.SCENARIO_CLASSES == {"van": classes.VAN} and classes.VAN.label == -1
    assert "van" not in CLASS_IDS and "van" not in vehicle_mix() and classes.VAN not in CLASSES
    assert TURNER_SIZES["van"] == PARKED_SIZES["van"] == (6.0, 2.1, 2.8)  # the sizes the scenarios always used
    assert (classes.VAN.length, classes.VAN.width, classes.VAN.height) == ((6.0, 6.0), (2.1, 2.1), (2.8, 3.2))
