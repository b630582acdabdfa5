"""Label grids: one int8 cell value per cell that names the layer seen there.

-1 unknown (unobserved), 0 observed with no layer, 1 + i for layer i (floor = 1).
"""

import numpy as np

from msg_adapters.errors import LabelRangeError
from msg_adapters.grid import to_int8

UNKNOWN = -1
EMPTY = 0
FLOOR_LAYER = 0


def labels_to_layers(labels, num_layers=16):
    """One-hot layers uint8 (num_layers, H, W) and the observed mask bool (H, W) of a label grid."""
    labels = to_int8(labels)
    if labels.size and (labels.min() < UNKNOWN or labels.max() > num_layers):
        raise LabelRangeError(
            f'labels must be in {UNKNOWN}..{num_layers}, '
            f'got {labels.min()}..{labels.max()}')
    layer_labels = np.arange(1, num_layers + 1, dtype=np.int8).reshape((-1,) + (1,) * labels.ndim)
    layers = (labels == layer_labels).view(np.uint8)
    return layers, labels != UNKNOWN


def _priority_order(present):
    """Layer indices, the one that wins a shared cell first.

    An object beats floor; a rarer object beats a more common one, because a small object
    drawn over by a large one would vanish from the map; ties go to the lower index.
    """
    cells = present.reshape(len(present), -1).sum(axis=1)
    is_floor = np.arange(len(present)) == FLOOR_LAYER
    return np.lexsort((np.arange(len(present)), cells, is_floor))


MAX_MASK_LAYERS = 16  # up to this many layers, the winner comes from a lookup table
# highest set bit of every 16-bit value (-1 for 0)
_TOP_BIT = np.full(1 << MAX_MASK_LAYERS, -1, np.int8)
for _b in range(MAX_MASK_LAYERS):
    _TOP_BIT[1 << _b:] = _b


def _winners_by_mask(present, order):
    """Label of the highest-priority present layer per cell (EMPTY where none), for C <= 16
    layers: a cell's present layers as one integer, bit C - 1 - rank for the layer of priority rank
    `rank`; its highest set bit names the winner. Faster than an argmax over the layer axis."""
    C = len(order)
    mask = np.zeros(present.shape[1:], np.uint16)
    for rank, layer in enumerate(order):
        mask |= present[layer].view(np.uint8).astype(np.uint16) << np.uint16(C - 1 - rank)
    label_of_bit = np.concatenate([[EMPTY], order[::-1] + 1]).astype(np.int8)  # index: bit + 1
    return label_of_bit[_TOP_BIT[mask].astype(np.intp) + 1]


def layers_to_labels(layers, threshold=0.5, observed=None):
    """Label grid int8 (H, W) of layers (C, H, W); a layer is present where value >= threshold.

    Cells with no present layer are EMPTY, or UNKNOWN where observed is given and False.
    """
    layers = np.asarray(layers)
    if not 1 <= len(layers) <= np.iinfo(np.int8).max:
        raise ValueError(f'need 1..127 layers to fit int8 labels, got {len(layers)}')
    present = layers >= threshold
    order = _priority_order(present)
    if len(layers) <= MAX_MASK_LAYERS:
        labels = _winners_by_mask(present, order)
    else:
        winner_rank = present[order].argmax(axis=0)  # first present layer in priority order
        labels = np.where(present.any(axis=0), order.astype(np.int8)[winner_rank] + 1,
                          EMPTY).astype(np.int8)
    any_present = labels != EMPTY
    if observed is not None:
        observed = np.asarray(observed, dtype=bool)
        if observed.shape != labels.shape:
            raise ValueError(f'observed has shape {observed.shape}, layers have {labels.shape}')
        labels[~observed & ~any_present] = UNKNOWN
    return labels
