"""Image sizes as the user sees them: WIDTHxHEIGHT on the command line and in printed text
(the OpenCV, ffmpeg and ImageMagick order), ``hw`` = (height, width) tuples inside the code.
"""
from __future__ import annotations

import argparse


def parse_size(text: str) -> tuple[int, int]:
    """An argparse type: 'WIDTHxHEIGHT' (pixels, both positive) -> hw = (height, width)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT in pixels, e.g. 640x480") from None
    if width < 1 or height < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: WIDTHxHEIGHT must both be positive")
    return height, width


def format_size(hw: tuple[int, int]) -> str:
    """hw = (height, width) -> 'WIDTHxHEIGHT', the way every size is printed."""
    height, width = hw
    return f"{width}x{height}"
