"""Sensor noise for simulated frames, cheap enough for 25 frames a second of 768x576.

Drawing 1.3 million normal samples a frame took 7 ms (cv2.randn), more than a third of the frame's
render: the noise is drawn once into a bank twice the frame's size, and each frame reads a window of
it at a random offset. Every pixel still gets N(0, std) independently of its neighbours (the bank is
white), and two frames share a noise pattern only if their offsets are equal, one chance in a
million at 768x576x3; what is given up is fresh randomness for every frame, which no detector here
can tell from this.
"""
from __future__ import annotations

import cv2
import numpy as np

BANK_FRAMES = 2  # the bank holds this many frames of noise


class SensorNoise:
    def __init__(self, std: float, seed: int) -> None:
        if not std >= 0:
            raise ValueError(f"camera noise std must be >= 0, got {std}")
        self.std = std
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.bank: np.ndarray | None = None

    def _bank_for(self, size: int) -> np.ndarray:
        if self.bank is None or self.bank.size != BANK_FRAMES * size:
            # int8 holds +-127 grey levels, 5 std up to a std of 25; int16 beyond
            dtype = np.int8 if 5 * self.std <= 127 else np.int16
            self.bank = np.empty(BANK_FRAMES * size, dtype)
            cv2.setRNGSeed(self.seed)
            cv2.randn(self.bank, 0.0, self.std)
        return self.bank

    def apply(self, image: np.ndarray) -> np.ndarray:
        """``image`` (uint8) plus noise, saturated to 0..255; the image itself if std is 0."""
        if self.std == 0:
            return image
        bank = self._bank_for(image.size)
        start = int(self.rng.integers(0, bank.size - image.size + 1))
        noise = bank[start:start + image.size].reshape(image.shape)
        return cv2.add(image, noise, dtype=cv2.CV_8U)
