"""A completed label grid as a standard occupancy grid (nav_msgs/OccupancyGrid convention: 0 free,
100 occupied, -1 unknown) that RViz's Map display and a nav2 costmap's static layer read as is."""
import numpy as np

from msg_adapters.labels import FLOOR_LAYER

FREE, OCCUPIED, UNKNOWN_OCCUPANCY = 0, 100, -1
FLOOR_LABEL = 1 + FLOOR_LAYER


def labels_to_occupancy(labels, observed, floor_prob, free_thresh=0.25, occupied_thresh=0.65):
    """-> int8 (H, W) occupancy of a completed map.

    labels: completed label grid (int, 0 no layer, 1 floor, 2.. objects); observed: bool (H, W);
    floor_prob: the completion's floor probability, 0..1 float or 0..100 int8 percent.
    Observed cells: floor 0, anything else (no layer: walls, clutter; objects) 100. Completed
    (unobserved) cells: objects 100; otherwise by occupancy probability p = 1 - floor_prob as
    map_server thresholds an image: p > occupied_thresh 100, p < free_thresh 0, else -1."""
    labels = np.asarray(labels)
    observed = np.asarray(observed, bool)
    floor = np.asarray(floor_prob)
    if floor.dtype == np.int8:
        floor = floor.astype(np.float32) / 100.0
    if labels.shape != observed.shape or labels.shape != floor.shape:
        raise ValueError(f'shapes differ: labels {labels.shape}, observed {observed.shape}, '
                         f'floor_prob {floor.shape}')
    if not 0.0 <= free_thresh <= occupied_thresh <= 1.0:
        raise ValueError(f'need 0 <= free_thresh <= occupied_thresh <= 1, got {free_thresh}, {occupied_thresh}')
    p = 1.0 - np.clip(floor.astype(np.float32), 0.0, 1.0)
    out = np.full(labels.shape, UNKNOWN_OCCUPANCY, np.int8)
    out[p < free_thresh] = FREE
    out[p > occupied_thresh] = OCCUPIED
    out[labels > FLOOR_LABEL] = OCCUPIED  # a completed object is an obstacle, however likely the floor
    out[observed] = np.where(labels[observed] == FLOOR_LABEL, FREE, OCCUPIED)
    return out
