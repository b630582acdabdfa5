"""Layer grids: one OccupancyGrid per layer, cell = probability in percent (0..100), -1 unknown."""

import numpy as np

from msg_adapters.errors import LabelRangeError, LayerMismatchError, MapFormatError
from msg_adapters.grid import grid_info, grid_values, to_int8

UNKNOWN_PERCENT = -1


def probs_to_percent(probs, known=None):
    """Probabilities as int8 percent, round(100 * p) clipped to 0..100; -1 where not known or NaN."""
    probs = np.asarray(probs)
    if probs.dtype.kind != 'f':
        probs = probs.astype(np.float32)
    scaled = probs * probs.dtype.type(100)
    unknown = np.isnan(scaled)
    np.rint(scaled, out=scaled)
    np.clip(scaled, 0, 100, out=scaled)
    scaled[unknown] = UNKNOWN_PERCENT
    percent = scaled.astype(np.int8)
    if known is not None:
        percent[~np.broadcast_to(np.asarray(known, dtype=bool), percent.shape)] = UNKNOWN_PERCENT
    return percent


def percent_to_probs(values):
    """Probabilities float32 in [0, 1] (0 where unknown) and the known mask of percent values."""
    values = to_int8(values)
    if values.size and (values.min() < UNKNOWN_PERCENT or values.max() > 100):
        raise LabelRangeError(
            f'percent values must be in {UNKNOWN_PERCENT}..100, '
            f'got {values.min()}..{values.max()}')
    known = values != UNKNOWN_PERCENT
    probs = np.where(known, values, 0).astype(np.float32)
    probs /= np.float32(100)
    return probs, known


def stack_layer_grids(msgs, num_layers=16, max_cells=None, names=None):
    """Probabilities float32 (C, H, W), observed bool (H, W) and GridInfo of C layer grids.

    The grids must share geometry and stamp: layers from different map updates do not
    describe one map. A cell is observed where every layer knows it. names: the topic of each
    grid, which an error names (else 'layer grid i').
    """
    if len(msgs) != num_layers:
        raise LayerMismatchError(f'expected {num_layers} layer grids, got {len(msgs)}')
    names = list(names) if names is not None else [f'layer grid {i}' for i in range(len(msgs))]
    infos = []
    for name, msg in zip(names, msgs):
        try:
            infos.append(grid_info(msg, max_cells=max_cells))
        except MapFormatError as e:
            raise type(e)(f'{name}: {e}') from None
    first = infos[0]
    for name, info in zip(names, infos):
        if not info.same_geometry(first):
            raise LayerMismatchError(f'{name}: info (geometry) {info} differs from {names[0]}\'s {first}')
        if info.stamp != first.stamp:
            raise LayerMismatchError(
                f'{name}: header.stamp {info.stamp} differs from {names[0]}\'s {first.stamp}')
    probs, known = [], []
    for name, msg, info in zip(names, msgs, infos):
        try:
            values = grid_values(msg, info)
        except MapFormatError as e:
            raise type(e)(f'{name}: {e}') from None
        try:
            p, k = percent_to_probs(values)
        except LabelRangeError as e:
            raise LabelRangeError(f'{name}: data: {e}') from None
        probs.append(p)
        known.append(k)
    return np.stack(probs), np.stack(known).all(axis=0), first
