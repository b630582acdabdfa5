"""Colours of label grids and likelihood heat maps (the demo's picture and the node's images):
lookup tables, so a 224 x 224 map is coloured in well under a millisecond."""
import numpy as np

# RGB per label value: -1 unknown, 0 observed with no layer, 1 + i layer i
UNKNOWN_RGB = (70, 70, 78)
EMPTY_RGB = (250, 250, 250)
LAYER_RGB = [
    (222, 210, 188),  # floor
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
    (174, 199, 232), (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213),
]


def label_palette() -> np.ndarray:
    """(18, 3) uint8 colours indexed by label + 1."""
    return np.array([UNKNOWN_RGB, EMPTY_RGB] + LAYER_RGB, np.uint8)


def _heat_ramp() -> np.ndarray:
    """(101, 3) uint8: p percent on a black-red-yellow-white ramp."""
    t = np.arange(101, dtype=np.float32) / 100.0
    rgb = np.stack([np.clip(3 * t, 0, 1), np.clip(3 * t - 1, 0, 1), np.clip(3 * t - 2, 0, 1)], -1)
    return (rgb * 255).astype(np.uint8)


def _by_byte(colours_of) -> np.ndarray:
    """(256, 3) uint8 table indexed by an int8 value's byte (value & 0xff)."""
    return np.array([colours_of(v if v < 128 else v - 256) for v in range(256)], np.uint8)


_PALETTE = label_palette()
_RAMP = _heat_ramp()
# indexed by the int8 value's byte: one np.take per grid (0.3 ms for 224 x 224 on 2 busy cores)
_LABELS = _by_byte(lambda v: _PALETTE[min(max(v + 1, 0), len(_PALETTE) - 1)])
_HEAT = _by_byte(lambda v: UNKNOWN_RGB if v < 0 else _RAMP[min(v, 100)])


def _int8_bytes(values) -> np.ndarray:
    values = np.asarray(values)
    if values.dtype != np.int8:
        values = np.clip(values, -128, 127).astype(np.int8)
    return values.view(np.uint8)


def labels_to_rgb(labels: np.ndarray) -> np.ndarray:
    """Label grid (H, W) -> (H, W, 3) uint8 in the label colours."""
    return np.take(_LABELS, _int8_bytes(labels), axis=0)


def percent_to_rgb(percent: np.ndarray) -> np.ndarray:
    """0..100 -> a black-red-yellow-white ramp; -1 (unknown) grey."""
    return np.take(_HEAT, _int8_bytes(percent), axis=0)
