"""argparse types for numeric options with a valid range (``--iters``, ``--ndisp``, ``--threshold``):
a value outside it is refused as the option is parsed, before any model or data is loaded, with
one line that names the range and what the number means, worded as config ranges are
(``must be >= 1``; README.md, "Configuration")."""
from __future__ import annotations

import argparse
import math
from collections.abc import Callable

ITERS_MEANING = "GRU iterations"


def whole_number(low: int, meaning: str, multiple_of: int = 1) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low`` (and a multiple of ``multiple_of``), else the
    one-line error ``'7': must be a multiple of 16 >= 16 (MEANING)``."""
    rule = f"{'a whole number' if multiple_of == 1 else f'a multiple of {multiple_of}'} >= {low}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low or value % multiple_of:
            raise argparse.ArgumentTypeError(f"{text!r}: must be {rule} ({meaning})")
        return value
    return parse


def positive_number(meaning: str) -> Callable[[str], float]:
    """An argparse type: a finite number > 0, else ``'-1': must be a number > 0 (MEANING)``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not 0 < value < math.inf:
            raise argparse.ArgumentTypeError(f"{text!r}: must be a number > 0 ({meaning})")
        return value
    return parse
