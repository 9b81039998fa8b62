"""`--backend onnx`: the shipped model run by ONNX Runtime agrees with PyTorch on a real pair.

Tolerance: the export's own (learner.export): at most TOLERANCE_PX = 0.1 px anywhere and
TOLERANCE_P99_PX = 0.01 px at the 99th percentile of the pixels (a tenth and a hundredth of
bad-1's 1 px), here on a real Middlebury pair (the export itself checks a textured pair; a real
one has long runs of one disparity and textureless regions, where round-off could add up
differently)."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from conftest import require_data

from learner.datasets import open_dataset
from learner.evaluate import make_predictor
from learner.export import TOLERANCE_P99_PX, TOLERANCE_PX
from learner.onnx_backend import cached_graph_path
from nsf.cli import main
from nsf.modelref import resolve_model

pytestmark = pytest.mark.slow  # one export (tracing, two verification runs) and a few full-size runs


@pytest.fixture
def venus():
    legacy = require_data("stereo", "middlebury-2001-2006", "manifest.json")
    (sample,) = [s for s in open_dataset(f"middlebury-legacy:{legacy}") if s.name == "Venus"]
    assert sample.left.shape[:2] == (383, 434)  # padded to 448x384 for the network
    return sample


def test_onnx_agrees_with_torch_on_a_real_pair_and_is_cached(tmp_path, monkeypatch, venus):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    checkpoint = resolve_model("ns-tiny", None)
    torch_predict, torch_label = make_predictor(checkpoint, device="cpu")
    onnx_predict, onnx_label = make_predictor(checkpoint, backend="onnx")
    reference = torch_predict(venus.left, venus.right, None)
    exported = onnx_predict(venus.left, venus.right, None)  # exports the 448x384 graph
    graph = cached_graph_path(checkpoint, 12, 384, 448)
    assert graph.is_file() and graph.parent == tmp_path / "cache" / "nsf" / "onnx"
    assert onnx_label == torch_label[:-1] + ", onnx)"
    diff = np.abs(exported - reference)
    assert exported.shape == reference.shape == venus.gt.shape
    assert diff.max() <= TOLERANCE_PX and np.percentile(diff, 99) <= TOLERANCE_P99_PX, (diff.max(), np.percentile(diff, 99))
    assert 5 < float(np.median(reference)) < 15  # a real prediction (Venus: GT median 7.4 px), not zeros

    written = graph.stat().st_mtime_ns
    again, _ = make_predictor(checkpoint, backend="onnx")  # the cached graph, not a new export
    assert graph.stat().st_mtime_ns == written and len(list(graph.parent.iterdir())) == 1
    np.testing.assert_array_equal(again(venus.left, venus.right, None), exported)


def test_eval_and_predict_take_the_onnx_backend(tmp_path, monkeypatch, capsys, venus):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    data = tmp_path / "data"
    for sub in ("left", "right"):
        (data / sub).mkdir(parents=True)
    cv2.imwrite(str(data / "left" / "v.png"), venus.left[:, :, ::-1])
    cv2.imwrite(str(data / "right" / "v.png"), venus.right[:, :, ::-1])
    legacy = require_data("stereo", "middlebury-2001-2006", "manifest.json")
    results = {}
    for backend in ("torch", "onnx"):
        out = tmp_path / f"{backend}.json"
        assert main(["eval", "--model", "ns-tiny", "--backend", backend, "--dataset", f"middlebury-legacy:{legacy}",
                     "--limit", "1", "--scale", "0.5", "--json", str(out)]) == 0
        results[backend] = json.loads(out.read_text())
    assert "onnx" in results["onnx"]["method"]
    for key in ("bad2", "epe"):  # 0.01 px at the 99th percentile moves a bad-2 pixel count by well under 1 %
        assert results["onnx"]["all"][key] == pytest.approx(results["torch"]["all"][key], abs=0.5)
    assert main(["predict", "--model", "ns-tiny", "--backend", "onnx", "--scale", "0.5", str(data / "left" / "v.png"),
                 str(data / "right" / "v.png"), "--out", str(tmp_path / "v.pfm")]) == 0  # eval's cached graph
    assert len(list((tmp_path / "cache" / "nsf" / "onnx").iterdir())) == 1
    capsys.readouterr()
    assert main(["predict", "--model", "ns-tiny", "--backend", "onnx", "--device", "cuda",
                 str(data / "left" / "v.png"), str(data / "right" / "v.png"), "--out", str(tmp_path / "w.pfm")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "onnx backend runs on the CPU" in err[0], err
