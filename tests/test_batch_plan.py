"""Batch manifests and plans: validation in one line, input expansion, option words, content keys, the lock."""

from __future__ import annotations

import os

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import sitepose
from sitepose.batch import hashing
from sitepose.batch.hashing import fingerprint, is_complete, task_key
from sitepose.batch.manifest import load_manifest, manifest_from_dict
from sitepose.batch.plan import plan_tasks
from sitepose.batch.runner import BatchLockedError, _Lock, run_batch
from sitepose.batch.stages import STAGES, click_command
from sitepose.cli.main import app
from sitepose.errors import InputError

runner = CliRunner()


@pytest.fixture
def site(tmp_path):
    (tmp_path / "vids").mkdir()
    for n in ("a", "b"):
        (tmp_path / "vids" / f"{n}.mp4").write_bytes(n.encode() * 10)
    (tmp_path / "vids" / "notes.txt").write_text("not a video")
    (tmp_path / "frames" / "cam1").mkdir(parents=True)
    (tmp_path / "frames" / "cam1" / "000.png").write_bytes(b"png")
    (tmp_path / "frames" / "cam2").mkdir()
    (tmp_path / "rig.yaml").write_text("family: tag36h11\n")
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / "p.json").write_text("{}")
    return tmp_path


def _manifest(root, jobs, **kw):
    path = root / "m.yaml"
    path.write_text(yaml.safe_dump({"out": "results", "jobs": jobs, **kw}))
    return load_manifest(path)


def test_inputs_folders_globs_and_option_words(site):
    m = _manifest(site, [
        {"stage": "markers track", "inputs": ["vids", "frames/cam*"], "options": {"rig": "rig.yaml", "fps": 10}},
        {"stage": "scan-process", "name": "lidar", "inputs": ["vids/a.mp4"],
         "options": {"warm_start": False, "ground": "nonflat"}},
    ], retries=3, timeout_s=50)
    tasks = plan_tasks(m)
    assert [t.task_id for t in tasks] == ["markers-track/a.jsonl", "markers-track/b.jsonl",
                                          "markers-track/cam1.jsonl", "markers-track/cam2.jsonl", "lidar/a.json"]
    a = tasks[0]
    rig = str((site / "rig.yaml").resolve())
    assert a.args == ("markers", "track", str((site / "vids/a.mp4").resolve()), "--fps", "10", "--rig", rig)
    assert a.option_files == (rig,) and a.out_dir == str((site / "results/markers-track").resolve())
    assert tasks[2].inputs == (str((site / "frames/cam1").resolve()),)   # a matched folder is one source
    assert tasks[4].args[-3:] == ("--ground", "nonflat", "--no-warm-start")
    assert (a.retries, a.timeout_s) == (3, 50)
    # A folder without the stage's files is one source when the stage reads folders (an image folder).
    m = _manifest(site, [{"stage": "keypoints predict", "inputs": ["frames/cam1"]}])
    assert [t.task_id for t in plan_tasks(m)] == ["keypoints-predict/cam1.jsonl"]
    m = _manifest(site, [{"stage": "ergo video", "inputs": ["vids/b.mp4"], "retries": 0}])
    (t,) = plan_tasks(m)
    assert t.out_name == "b" and t.retries == 0     # ergo video writes a folder


def test_name_or_file_options(site):
    """`machine` is a preset name or a YAML: a file is resolved and hashed, a name passed as it is."""
    (site / "machines").mkdir()
    (site / "machines" / "big.yaml").write_text("name: big\n")
    (site / "midsize-20t").write_text("a file that happens to share a preset's name")
    (a,) = plan_tasks(_manifest(site, [{"stage": "scan process", "inputs": ["vids/a.mp4"],
                                        "options": {"machine": "machines/big.yaml"}}]))
    big = str((site / "machines" / "big.yaml").resolve())
    assert a.args[-2:] == ("--machine", big) and a.option_files == (big,)
    (b,) = plan_tasks(_manifest(site, [{"stage": "scan process", "inputs": ["vids/a.mp4"],
                                        "options": {"machine": "midsize-20t"}}]))
    assert b.args[-2:] == ("--machine", "midsize-20t") and b.option_files == ()


@pytest.mark.parametrize(("jobs", "match"), [
    ([{"stage": "markers dance", "inputs": ["vids"]}], r"jobs\[0\]\.stage: unknown stage 'markers dance'"),
    ([{"stage": "markers track", "inputs": ["vids"], "options": {"rgi": "rig.yaml"}}],
     r"jobs\[0\]\.options\.rgi: no such option of `sitepose markers track`"),
    ([{"stage": "markers track", "inputs": ["vids"], "options": {"out": "x.jsonl"}}],
     r"options\.out: the batch names the output itself"),
    ([{"stage": "scan process", "inputs": ["vids"], "options": {"ply-dir": "plys"}}],
     r"options\.ply-dir: the batch names the output itself"),
    ([{"stage": "markers track", "inputs": ["vids"], "options": {"rig": "rig.yaml", "max_frames": 0}}],
     r"jobs\[0\]\.options: Invalid value for '--max-frames': Input should be greater than or equal to 1"),
    ([{"stage": "scan process", "inputs": ["vids"], "options": {"warm_start": "yes"}}],
     r"options\.warm_start: expected true or false"),
    ([{"stage": "markers track", "inputs": ["missing/*.mp4"]}], r"inputs\[0\]: 'missing/\*\.mp4' matches nothing"),
    ([{"stage": "markers track", "inputs": ["nope.mp4"]}], r"inputs\[0\]: 'nope.mp4': no such file or folder"),
    ([{"stage": "ergo score", "inputs": ["vids"]}], r"inputs\[0\]: folder 'vids' has no \.json files"),
    ([{"stage": "markers track", "inputs": ["vids/a.mp4", "frames/cam1/../../vids"], "options": {"rig": "rig.yaml"}}],
     r"both give the output markers-track/a\.jsonl"),
    ([{"stage": "ergo score", "inputs": ["poses"]}, {"stage": "ergo score", "inputs": ["poses"]}],
     r"jobs\[1\]\.name: 'ergo-score' is used by an earlier job"),
    ([{"stage": "ergo score", "inputs": []}], r"jobs\[0\]\.inputs: List should have at least 1 item"),
    ([{"stage": "ergo score", "inputs": ["poses"], "retry": 2}], r"jobs\[0\]\.retry: Extra inputs"),
    ([{"stage": "ergo score", "inputs": ["poses"], "name": "a/b"}], r"jobs\[0\]\.name: .*plain folder name"),
])
def test_bad_manifests_one_line(site, jobs, match):
    with pytest.raises(InputError, match=match):
        plan_tasks(_manifest(site, jobs))


def test_safety_stage_schema(site):
    """`safety` takes pairs of inputs; where this sitepose has no `safety` command the manifest says so."""
    jobs = [{"stage": "safety", "inputs": [{"machines": "poses/p.json", "workers": "poses/p.json"}]}]
    if click_command(STAGES["safety"]) is None:
        with pytest.raises(InputError, match=r"stage: `sitepose safety` is not available"):
            plan_tasks(_manifest(site, jobs))
        pytest.skip("`sitepose safety` is not in this tree: the stage's runs are not tested here")
    with pytest.raises(InputError, match=r"takes a mapping with keys machines, workers"):
        plan_tasks(_manifest(site, [{"stage": "safety", "inputs": ["poses/p.json"]}]))


def test_manifest_file_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("out: [unclosed\n")
    with pytest.raises(InputError, match=r"bad.yaml: \(top level\): not valid YAML at line 2"):
        load_manifest(bad)
    with pytest.raises(InputError, match=r"m: expected a mapping with 'out' and 'jobs', got list"):
        manifest_from_dict([1], "m")
    with pytest.raises(InputError, match=r"m: jobs: Field required"):
        manifest_from_dict({"out": "x"}, "m")
    res = runner.invoke(app, ["batch", "run", str(tmp_path / "none.yaml")])
    assert res.exit_code == 2 and res.output.strip() == f"error: {tmp_path / 'none.yaml'}: no such manifest file"
    res = runner.invoke(app, ["batch", "status", str(tmp_path)])
    assert res.exit_code == 2 and "not a batch output root" in res.output and "Traceback" not in res.output


def test_key_follows_content_options_and_version(site, monkeypatch):
    m = _manifest(site, [{"stage": "ergo score", "inputs": ["poses"], "options": {"load_kg": 5}}])
    (t,) = plan_tasks(m)
    p = site / "poses" / "p.json"
    k0 = task_key(t, fingerprint(t.inputs))
    st0 = p.stat()
    os.utime(p, ns=(st0.st_atime_ns, st0.st_mtime_ns + 10**9))   # touched, same content: same key
    prints = fingerprint(t.inputs)
    assert task_key(t, prints) == k0 and prints[str(p.resolve())]["mtime_ns"] == st0.st_mtime_ns + 10**9
    p.write_text('{"x": 1}')
    assert task_key(t, fingerprint(t.inputs)) != k0
    p.write_text("{}")
    assert task_key(t, fingerprint(t.inputs)) == k0
    (t5,) = plan_tasks(_manifest(site, [{"stage": "ergo score", "inputs": ["poses"], "options": {"load_kg": 6}}]))
    assert task_key(t5, fingerprint(t5.inputs)) != k0
    monkeypatch.setattr(hashing, "__version__", "99.0")
    assert task_key(t, fingerprint(t.inputs)) != k0
    # Never complete without a record, and --force never trusts one.
    assert is_complete(t)[0] is False and is_complete(t, force=True)[0] is False


@settings(max_examples=40, deadline=None)
@given(a=st.binary(max_size=3000), b=st.binary(max_size=3000))
def test_fingerprint_equal_iff_content_equal(tmp_path_factory, a, b):
    d = tmp_path_factory.mktemp("fp")
    (d / "a").write_bytes(a)
    (d / "b").write_bytes(b)
    fa, fb = fingerprint([d / "a"])[str(d / "a")], fingerprint([d / "b"])[str(d / "b")]
    assert (fa["sha256"] == fb["sha256"]) == (a == b) and fa["size"] == len(a)
    # A known entry with the same size and mtime is trusted without re-reading the file.
    known = {str(d / "a"): {**fa, "sha256": "cached"}}
    assert fingerprint([d / "a"], known)[str(d / "a")]["sha256"] == "cached"


def test_worker_with_another_release_refuses(site):
    from sitepose.batch.task import run_task

    (t,) = plan_tasks(_manifest(site, [{"stage": "ergo score", "inputs": ["poses"]}]))
    res = run_task({**t.to_dict(), "key": "k", "files": {}, "run_id": "r", "attempt": 1, "sitepose": "0.0.1"})
    assert not res["ok"] and not res["retry"]
    assert res["error"].startswith(f"the worker has sitepose {sitepose.__version__}, the batch 0.0.1")
    assert not (site / "results").exists()


def test_second_batch_on_a_root_refuses(site):
    m = _manifest(site, [{"stage": "ergo score", "inputs": ["poses"]}])
    lock = _Lock(m.root)
    try:
        with pytest.raises(BatchLockedError, match=r"another batch is running on this output root"):
            run_batch(m)
        res = runner.invoke(app, ["batch", "run", str(site / "m.yaml"), "--quiet"])
        assert res.exit_code == 1 and "another batch is running" in res.output
    finally:
        lock.release()
