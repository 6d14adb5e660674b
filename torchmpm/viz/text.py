"""Labels in frames and plots: a built-in 3x5 bitmap font, so no font files or libraries are needed."""
from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np

__all__ = ["draw_text", "text_size"]

# 3x5 bitmap font for labels (rows top to bottom, bits left to right); lower case draws as upper case.
_GLYPHS = {
    "0": "111101101101111", "1": "010110010010111", "2": "111001111100111", "3": "111001111001111",
    "4": "101101111001001", "5": "111100111001111", "6": "111100111101111", "7": "111001010010010",
    "8": "111101111101111", "9": "111101111001111", ".": "000000000000010", "-": "000000111000000",
    "+": "000010111010000", " ": "000000000000000", ":": "000010000010000", ",": "000000000010100",
    "(": "001010010010001", ")": "100010010010100", "/": "001001010100100", "=": "000111000111000",
    "_": "000000000000111", "'": "010010000000000", "%": "101001010100101", "^": "010101000000000",
    "<": "001010100010001", ">": "100010001010100", "*": "000101010101000",
    "A": "010101111101101", "B": "110101110101110", "C": "011100100100011", "D": "110101101101110",
    "E": "111100110100111", "F": "111100110100100", "G": "011100101101011", "H": "101101111101101",
    "I": "111010010010111", "J": "001001001101010", "K": "101101110101101", "L": "100100100100111",
    "M": "101111111101101", "N": "110101101101101", "O": "010101101101010", "P": "110101110100100",
    "Q": "010101101110011", "R": "110101110101101", "S": "011100010001110", "T": "111010010010010",
    "U": "101101101101011", "V": "101101101010010", "W": "101101111111101", "X": "101101010101101",
    "Y": "101101010010010", "Z": "111001010100111",
}


def text_size(text: str, scale: int = 2) -> Tuple[int, int]:
    """``(height, width)`` in pixels of ``text`` drawn by :func:`draw_text`."""
    return 5 * scale, max(len(text) * 4 - 1, 0) * scale


def draw_text(img: np.ndarray, text: str, top: int, left: int, scale: int = 2,
              color: Sequence[float] = (0.1, 0.1, 0.1)) -> None:
    """Write ``text`` into ``img`` (``[H, W, 3]``, in place) with the built-in 3x5 pixel font.

    ``top``/``left``: pixel of the first glyph's top-left corner; ``scale``: pixels
    per font pixel. Letters draw as capitals; unknown characters as spaces;
    whatever falls outside the image is clipped.
    """
    H, W = img.shape[:2]
    for k, ch in enumerate(text):
        bits = _GLYPHS.get(ch.upper(), _GLYPHS[" "])
        for idx, b in enumerate(bits):
            if b == "1":
                r, c = divmod(idx, 3)
                y, x = top + r * scale, left + (k * 4 + c) * scale
                img[min(max(y, 0), H):min(max(y + scale, 0), H), min(max(x, 0), W):min(max(x + scale, 0), W)] = color
