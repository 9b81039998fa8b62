"""PFM files (common.pfm, used by nsf scene render and the learner's readers): round trips in
both byte orders and both channel counts, files written byte by byte, the NaN/inf convention
(NaN in memory, inf on disk), and one-line errors for files that are not PFM."""
from __future__ import annotations

import numpy as np
import pytest

from common.errors import UserError
from common.pfm import read_pfm, write_pfm


@pytest.mark.parametrize("little_endian", [True, False])
def test_pfm_round_trip_both_byte_orders(tmp_path, little_endian):
    rng = np.random.default_rng(0)
    grey = rng.uniform(0, 200, (7, 5)).astype(np.float32)
    grey[2, 3] = np.nan
    colour = rng.normal(size=(4, 6, 3)).astype(np.float32)
    for name, image in (("grey.pfm", grey), ("colour.pfm", colour)):
        write_pfm(tmp_path / name, image, little_endian=little_endian)
        back = read_pfm(tmp_path / name)
        assert back.dtype == np.float32 and back.shape == image.shape
        np.testing.assert_array_equal(back, image)  # NaN <-> inf on disk, compared equal as NaN
    header = (tmp_path / "grey.pfm").read_bytes().split(b"\n")[:3]
    assert header[0] == b"Pf" and header[1] == b"5 7" and (float(header[2]) < 0) == little_endian
    assert (tmp_path / "colour.pfm").read_bytes().startswith(b"PF\n6 4\n")
    assert np.isinf(read_pfm(tmp_path / "grey.pfm", invalid_to_nan=False)[2, 3])   # stored as inf


def test_pfm_reader_against_hand_written_big_endian_bytes(tmp_path):
    # 3 x 2 image, top row [1,2,3], bottom row [4,5,6]: stored bottom row first, big endian.
    data = b"Pf\n3 2\n1.0\n" + np.array([4, 5, 6, 1, 2, 3], dtype=">f4").tobytes()
    (tmp_path / "be.pfm").write_bytes(data)
    assert read_pfm(tmp_path / "be.pfm").tolist() == [[1, 2, 3], [4, 5, 6]]
    # 1 x 2 colour image: each pixel's three channels stored together, bottom row first.
    data = b"PF\n1 2\n1.0\n" + np.array([4, 5, 6, 1, 2, 3], dtype=">f4").tobytes()
    (tmp_path / "be3.pfm").write_bytes(data)
    assert read_pfm(tmp_path / "be3.pfm").tolist() == [[[1, 2, 3]], [[4, 5, 6]]]


def test_hand_written_inf_reads_as_nan_unless_the_stored_values_are_asked_for(tmp_path):
    # Middlebury marks pixels without ground truth with inf; little endian, one row.
    data = b"Pf\n3 1\n-1.0\n" + np.array([1.5, np.inf, -np.inf], dtype="<f4").tobytes()
    (tmp_path / "inf.pfm").write_bytes(data)
    np.testing.assert_array_equal(read_pfm(tmp_path / "inf.pfm"), [[1.5, np.nan, np.nan]])
    assert read_pfm(tmp_path / "inf.pfm", invalid_to_nan=False).tolist() == [[1.5, np.inf, -np.inf]]


def test_files_that_are_not_pfm_are_one_line_user_errors(tmp_path):
    (tmp_path / "bad.pfm").write_bytes(b"P6\n3 2\n255\n")
    (tmp_path / "short.pfm").write_bytes(b"Pf\n3 2\n-1.0\n" + bytes(8))
    for name, message in (("bad.pfm", "not a PFM file"), ("short.pfm", "PFM data truncated"),
                          ("none.pfm", "PFM file not found")):
        with pytest.raises(UserError, match=message) as e:
            read_pfm(tmp_path / name)
        assert str(e.value).startswith(str(tmp_path / name)) and "\n" not in str(e.value)
    with pytest.raises(ValueError, match=r"need \[H,W\] or \[H,W,3\]"):
        write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2), np.float32))
