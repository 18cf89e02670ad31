"""Motion masks from OpenCV's MOG2 (paper section 3.2, Algorithm 1; spec section 2.4).

One background model per episode, re-created at every reset and fed the first frame; each later
frame gives one binary mask (0/1, uint8, 64x64). Shadows are treated as background
(detectShadows=False, so MOG2 outputs only 0 and 255)."""

import cv2
import numpy as np


class Mog2Masker:
    def __init__(self, history: int = 500, var_threshold: float = 16.0, detect_shadows: bool = False):
        self.history = int(history)
        self.var_threshold = float(var_threshold)
        self.detect_shadows = bool(detect_shadows)
        self.model = None

    def describe(self):
        return {
            "kind": "mog2-opencv",
            "history": self.history,
            "var_threshold": self.var_threshold,
            "detect_shadows": self.detect_shadows,
            "shadows": "background",
            "opencv": cv2.__version__,
        }

    def reset(self, first: np.ndarray):
        self.model = cv2.createBackgroundSubtractorMOG2(
            history=self.history, varThreshold=self.var_threshold, detectShadows=self.detect_shadows
        )
        self.model.apply(first)

    def mask(self, frame: np.ndarray) -> np.ndarray:
        if self.model is None:
            raise RuntimeError("Mog2Masker.mask called before reset")
        raw = self.model.apply(frame)
        # 255 = foreground; 127 (shadows, only with detect_shadows) counts as background.
        return np.ascontiguousarray(raw == 255, dtype=np.uint8)
