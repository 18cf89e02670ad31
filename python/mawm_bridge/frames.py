"""Frame resizing shared by the environments."""

import cv2
import numpy as np

SIDE = 64


def to_64(frame: np.ndarray) -> np.ndarray:
    """RGB uint8 (H, W, 3) -> (64, 64, 3) uint8 with area interpolation, C-contiguous."""
    if frame.shape[0] != SIDE or frame.shape[1] != SIDE:
        frame = cv2.resize(frame, (SIDE, SIDE), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(frame, dtype=np.uint8)
