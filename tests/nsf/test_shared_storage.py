"""runtime.storage: a job whose buffer, run folder and scenes live on an object store (a local
S3 server: conftest.s3), in one process; scenes stored once for workers elsewhere; the node
check. The same on a Ray cluster with a node that cannot see the workspace:
tests/test_cluster_no_shared_disk.py."""
from __future__ import annotations

import json
import shutil

import pytest
import s3fs
import torch

from conftest import ROOT, TINY_SMALL, sets, shifted_pair
from nsf.cli import main
from nsf.job.node_check import mismatch, versions
from nsf.job.run_folder import RunFolder
from nsf.job.shared_scenes import CACHE as SCENE_CACHE
from nsf.job.shared_scenes import fetch_scene, share_scene

TINY = ROOT / "configs" / "job-tiny.yaml"

pytestmark = pytest.mark.usefixtures("remote_caches")


def storage_sets(root: str, options: dict) -> list[str]:
    """--set items putting a job's storage at ROOT/nsf with these storage options."""
    inline = ", ".join(f"{k}: {v}" for k, v in options.items())
    return [f"runtime.storage={root}/nsf", f"buffer.storage_options={{{inline}}}"]


def option_flags(options: dict) -> list[str]:
    return [arg for key, value in options.items() for arg in ("--storage-option", f"{key}={value}")]


@pytest.mark.slow
def test_a_local_job_keeps_buffer_and_run_on_the_object_store_and_resumes_from_it(tmp_path, s3, capsys):
    root, options = s3
    fs = s3fs.S3FileSystem(**options, skip_instance_cache=True)
    ws = tmp_path / "ws"
    job = [*sets(TINY_SMALL), *sets(storage_sets(root, options)), "--set", "learner.steps=8",
           "--set", "learner.checkpoint_every=4"]
    assert main(["run", str(TINY), "--local", "--workspace", str(ws), *job]) == 0
    out = capsys.readouterr().out
    run = f"{root}/nsf/runs/tiny"
    assert f"{run}/checkpoints/step_0000008.pt" in out                  # the summary names the object
    assert sorted(p.rsplit("/", 1)[1] for p in fs.glob(f"{run[5:]}/checkpoints/*")) == \
        ["step_0000004.pt", "step_0000008.pt"]                        # no .partial left, nothing else
    assert fs.exists(f"{run[5:]}/metrics.csv") and fs.glob(f"{run[5:]}/tb/*")
    assert not (ws / "runs" / "tiny" / "checkpoints").exists()          # nothing of the run on this disk
    assert not (ws / "buffers" / "tiny").exists() and fs.exists(f"{root[5:]}/nsf/buffers/tiny/zarr.json")

    # a new run over it is refused in one line; --resume goes on from the newest checkpoint that
    # loads, here step 4 (step 8's object cut short), and the metrics of the steps after it go
    assert main(["run", str(TINY), "--local", "--workspace", str(ws), *job]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "already holds checkpoints" in err and run in err, err
    newest = f"{run[5:]}/checkpoints/step_0000008.pt"
    fs.pipe_file(newest, fs.cat_file(newest)[:1000])
    shutil.rmtree(RunFolder(run, options).local, ignore_errors=True)    # another machine: no local copy
    assert main(["run", str(TINY), "--local", "--workspace", str(ws), *job, "--set", "learner.steps=12",
                 "--resume"]) == 0
    out = capsys.readouterr().out
    assert "nsf run: finished at step 12/12" in out, out[-1500:]
    metrics = fs.cat_file(f"{run[5:]}/metrics.csv").decode().splitlines()
    assert [int(line.split(",")[0]) for line in metrics[1:]] == list(range(1, 5)) + list(range(5, 13))

    # nsf eval and export read the run from there
    pair = shifted_pair(tmp_path / "pair")
    assert main(["eval", "--model", run, *option_flags(options), "--dataset", f"folder:{pair}", "--scale", "1",
                 "--json", str(tmp_path / "eval.json")]) == 0
    assert json.loads((tmp_path / "eval.json").read_text())["method"].startswith("step_0000012 ")
    capsys.readouterr()
    assert main(["eval", "--model", f"{root}/nsf/runs/nothing", *option_flags(options), "--dataset",
                 f"folder:{pair}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no checkpoint there loads" in err, err


def test_a_scene_is_stored_once_and_fetched_whole(tmp_path, s3):
    from factory.scenes.synth import make_scene
    root, options = s3
    scene = tmp_path / "scenes" / "room"
    make_scene(scene, "room", layout="room", n_views=4, width=24, height=16, seed=2)
    url, sent = share_scene(scene, "room", f"{root}/nsf", options, "exact")
    files = {"scene.json", "synth.json"}
    assert sent == sum((scene / f).stat().st_size for f in files) > 0
    assert share_scene(scene, "room", f"{root}/nsf", options, "exact") == (url, 0)      # stored before
    shutil.rmtree(SCENE_CACHE / f"room-{url.rsplit('/', 1)[1]}", ignore_errors=True)
    local, got = fetch_scene(url, options, "exact")
    assert got == sent and {p.name for p in local.iterdir()} == files
    assert all((local / f).read_bytes() == (scene / f).read_bytes() for f in files)
    assert fetch_scene(url, options, "exact") == (local, 0)                             # cached
    # a changed scene is a new folder; the old one stays for the workers that render it
    (scene / "synth.json").write_text((scene / "synth.json").read_text() + " ")
    changed, _ = share_scene(scene, "room", f"{root}/nsf", options, "exact")
    assert changed != url and changed.rsplit("/", 2)[0] == url.rsplit("/", 2)[0]
    with pytest.raises(FileNotFoundError, match="no stored scene there"):
        fetch_scene(f"{root}/nsf/scenes/room/0123456789abcdef", options, "exact")


def test_a_run_folder_uploads_checkpoints_whole_and_drops_what_the_learner_dropped(tmp_path, s3):
    root, options = s3
    fs = s3fs.S3FileSystem(**options, skip_instance_cache=True)
    run = RunFolder(f"{root}/runs/r", options)
    local = run.open(resume=False)
    (local / "checkpoints").mkdir(parents=True)
    for step in (1, 2):
        torch.save({"state_dict": {}, "info": {"step": step}}, local / "checkpoints" / f"step_{step:07d}.pt")
    (local / "metrics.csv").write_text("step,loss\n1,0.5\n")
    assert run.sync() == 3 and run.sync() == 0                         # only what changed
    (local / "checkpoints" / "step_0000001.pt").unlink()               # keep_checkpoints dropped it
    (local / "metrics.csv").write_text("step,loss\n1,0.5\n2,0.4\n")
    assert run.sync() == 1
    listed = sorted(p.rsplit("/", 1)[1] for p in fs.find(f"{root[5:]}/runs/r"))
    assert listed == ["metrics.csv", "step_0000002.pt"]
    assert run.shown(str(local / "checkpoints" / "step_0000002.pt")) == f"{root}/runs/r/checkpoints/step_0000002.pt"
    other = RunFolder(f"{root}/runs/r", options)
    assert other.pull() == other.local / "checkpoints" / "step_0000002.pt"
    assert (other.local / "metrics.csv").read_text().endswith("2,0.4\n")
    # a learner that died after writing step 3 here, before uploading it: the resume keeps and uploads it
    torch.save({"state_dict": {}, "info": {"step": 3}}, local / "checkpoints" / "step_0000003.pt")
    again = RunFolder(f"{root}/runs/r", options)
    assert again.open(resume=True) == local and (local / "checkpoints" / "step_0000003.pt").is_file()
    fs.invalidate_cache()                                              # s3fs keeps listings
    assert fs.exists(f"{root[5:]}/runs/r/checkpoints/step_0000003.pt")
    # otherwise (nothing newer here) the resume pulls the run afresh
    (local / "checkpoints" / "step_0000003.pt").unlink()
    assert RunFolder(f"{root}/runs/r", options).open(resume=True) == local
    assert sorted(p.name for p in (local / "checkpoints").iterdir()) == ["step_0000003.pt"]


def test_a_node_of_other_versions_is_named_with_the_mismatch():
    here = versions()
    assert set(here) == {"python", "ray", "torch", "numpy", "zarr"} and mismatch(here) is None
    assert here["torch"].count(".") == 1 and "+" not in here["torch"]     # a CUDA and a CPU build alike
    older = dict(here, torch="1.13", ray="2.9.0")
    assert mismatch(older) == f"ray {here['ray']} here, 2.9.0 on the driver; torch {here['torch']} here, 1.13 on the driver"
