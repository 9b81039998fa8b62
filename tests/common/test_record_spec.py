"""The triplet record has one spec (common/record.py): no module restates its field names, the
store is laid out from it, a record the factory's builder makes passes its validation and comes
back through the buffer as a batch of the spec's dtypes and shapes, and a record with a wrong
dtype or shape is refused naming the field."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest

from buffer import BufferConfig, BufferError, Coordinator, Reader, RecordRejected, Store, Writer
from buffer.reader import read_valid
from common.record import ARRAYS, CHECKSUM_ORDER, NAMES, VIEWS, TripletMeta, layout_problem, record_problem
from factory.scene import Scene
from factory.scenes.synth import SynthRenderer, make_scene
from factory.triplets.sampling import render_triplet

ROOT = Path(__file__).resolve().parents[2]
SCANNED = ("buffer", "factory", "learner", "nsf")
H, W = 24, 32


def _strings(node: ast.AST) -> set[str]:
    """The string constants a tuple / list / set literal holds, or a dict literal's keys."""
    items = node.keys if isinstance(node, ast.Dict) else getattr(node, "elts", [])
    return {item.value for item in items if isinstance(item, ast.Constant) and isinstance(item.value, str)}


def test_no_module_restates_the_record_field_names():
    """A literal holding every array name of the record, or its three view names, outside the
    spec is a second copy of the contract (it would miss a field added to the spec)."""
    found = []
    for folder in SCANNED:
        for path in sorted((ROOT / folder).rglob("*.py")):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, (ast.Tuple, ast.List, ast.Set, ast.Dict)):
                    names = _strings(node)
                    if set(NAMES) <= names or set(VIEWS) <= names:
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno} {sorted(names)}")
    assert found == [], "record field names restated outside common/record.py (use its NAMES / VIEWS / ARRAYS):\n" \
        + "\n".join(found)


def test_the_spec_is_the_documented_record():
    """docs/interfaces.md's "Triplet record" block and the spec name the same fields, dtypes and shapes."""
    spec = {s.name: (s.dtype, s.shape(H, W), s.batch_dtype) for s in ARRAYS}
    assert spec == {"left": ("uint8", (H, W, 3), "uint8"), "center": ("uint8", (H, W, 3), "uint8"),
                    "right": ("uint8", (H, W, 3), "uint8"), "disparity": ("float32", (H, W), "float32"),
                    "ao": ("float16", (H, W), "float32")}
    assert CHECKSUM_ORDER == NAMES and VIEWS == NAMES[:3]
    text = (ROOT / "docs" / "interfaces.md").read_text()
    block = text[text.index("## Triplet record"):]
    block = block[:block.index("```", block.index("```") + 3)]
    documented = dict(re.findall(r'"(\w+)": (uint8|float16|float32)', block))
    assert documented == {s.name: s.dtype for s in ARRAYS}
    for key in TripletMeta.__annotations__:
        assert f'"{key}"' in block, f"meta key {key} missing from docs/interfaces.md's record"


def test_a_store_is_laid_out_from_the_spec(tmp_path):
    store = Store.create(str(tmp_path / "buf"), capacity=3, height=H, width=W)
    for spec in ARRAYS:
        array = store.group[spec.name]
        assert (array.dtype, array.shape, array.chunks) == (np.dtype(spec.dtype), (3,) + spec.shape(H, W),
                                                            (1,) + spec.shape(H, W))


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict:
    """A record from the factory's builder: the exact renderer of a small procedural scene."""
    root = tmp_path_factory.mktemp("scene") / "room"
    make_scene(root, "room", n_views=4, width=W, height=H)
    frame = Scene.load(root).frames[0]
    return render_triplet(SynthRenderer.from_scene(root), frame.K, frame.cam_from_world, 0.05, H, W, scene="room")


@pytest.fixture
def record(built) -> dict:
    """A copy of the built record, free to spoil."""
    return {key: value.copy() if isinstance(value, np.ndarray) else dict(value) for key, value in built.items()}


def test_a_builder_record_passes_the_spec_and_round_trips_through_the_buffer(tmp_path, record):
    assert record_problem(record, H, W) is None
    assert set(record) == set(NAMES) | {"meta"} and set(record["meta"]) == set(TripletMeta.__annotations__)
    coordinator = Coordinator(BufferConfig(url=str(tmp_path / "buf"), capacity=2, height=H, width=W, min_fill=1))
    try:
        slot = Writer(coordinator.store, coordinator).write(record, timeout=5)
        arrays, meta = read_valid(coordinator.store, slot, coordinator.index.slots[slot].version)
        for name in NAMES:
            assert arrays[name].dtype == record[name].dtype and np.array_equal(arrays[name], record[name])
        assert meta["scene"] == "room" and meta["K"] == record["meta"]["K"]
        reader = Reader(coordinator.store, coordinator, batch_size=1, prefetch=0)
        batch = reader.next_batch(timeout=30)
        reader.close()
    finally:
        coordinator.close()
    for spec in ARRAYS:
        tensor = batch[spec.name]
        assert (str(tensor.dtype), tuple(tensor.shape)) == (f"torch.{spec.batch_dtype}", spec.batch_shape(1, H, W))
        assert np.array_equal(tensor[0].numpy(), record[spec.name].astype(spec.batch_dtype))
    assert batch["meta"][0]["slot"] == slot


def _other_dtype(dtype: str) -> str:
    return "float64" if dtype != "float64" else "float32"


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("defect", ["wrong_dtype", "wrong_shape", "missing_array"])
def test_a_wrong_field_is_refused_naming_it(tmp_path, record, name, defect):
    if defect == "wrong_dtype":
        record[name] = record[name].astype(_other_dtype(record[name].dtype.name))
    elif defect == "wrong_shape":
        record[name] = record[name][:, 1:]
    else:
        del record[name]
    reason, detail = layout_problem(record, H, W)
    assert reason == defect and f"record field '{name}' must be" in detail
    coordinator = Coordinator(BufferConfig(url=str(tmp_path / "buf"), capacity=2, height=H, width=W, min_fill=1))
    try:
        with pytest.raises(RecordRejected, match=f"record field '{name}' must be") as err:
            Writer(coordinator.store, coordinator).write(record, timeout=5)
        assert err.value.reason == defect
        with pytest.raises(BufferError, match=f"record field '{name}' must be"):
            coordinator.store.write_slot(0, record, dict(record.get("meta") or {}, version=1))
        assert coordinator.stats()["ready"] == 0
    finally:
        coordinator.close()
