"""msg_adapters.labels_to_occupancy: a completed label grid as nav_msgs/OccupancyGrid values."""
import numpy as np
import pytest

from msg_adapters import labels_to_occupancy, UNKNOWN

FLOOR, CHAIR = 1, 2


def test_observed_cells_follow_their_labels_and_completed_ones_the_floor_probability():
    labels = np.array([[FLOOR, 0, CHAIR, FLOOR, FLOOR, FLOOR, 0, CHAIR]], np.int8)
    observed = np.array([[True, True, True, False, False, False, False, False]])
    floor = np.array([[0.0, 1.0, 1.0, 0.9, 0.5, 0.2, 0.9, 1.0]], np.float32)
    occ = labels_to_occupancy(labels, observed, floor, free_thresh=0.25, occupied_thresh=0.65)
    # observed: floor free, no layer (walls) and objects occupied, whatever the probability says
    # completed: p = 1 - floor: 0.1 free, 0.5 unknown, 0.8 occupied; completed objects occupied
    np.testing.assert_array_equal(occ, [[0, 100, 100, 0, UNKNOWN, 100, 0, 100]])
    assert occ.dtype == np.int8


def test_percent_input_and_threshold_edges():
    labels = np.full((1, 3), FLOOR, np.int8)
    observed = np.zeros((1, 3), bool)
    percent = np.array([[75, 36, 100]], np.int8)  # p = 0.25 (exactly), 0.64, 0.0
    occ = labels_to_occupancy(labels, observed, percent, 0.25, 0.65)
    np.testing.assert_array_equal(occ, [[UNKNOWN, UNKNOWN, 0]])  # p == free_thresh is not free


def test_bad_arguments():
    labels = np.zeros((2, 2), np.int8)
    with pytest.raises(ValueError, match='shapes differ'):
        labels_to_occupancy(labels, np.zeros((2, 3), bool), np.zeros((2, 2)))
    with pytest.raises(ValueError, match='free_thresh <= occupied_thresh'):
        labels_to_occupancy(labels, np.zeros((2, 2), bool), np.zeros((2, 2)), 0.7, 0.6)
