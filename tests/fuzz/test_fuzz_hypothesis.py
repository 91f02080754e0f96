"""The longer, Hypothesis-driven fuzz run (``SITEPOSE_FUZZ=long``, ``make fuzz``): random documents and bytes.

Readers may only raise :class:`~sitepose.errors.InputError` (whose text names the file); the CLI may only exit
0, 1 or 2 with no traceback. A small smoke version of each property runs by default (few examples).
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.errors import InputError

LONG = os.environ.get("SITEPOSE_FUZZ", "") == "long"
N = 400 if LONG else 15
SETTINGS = settings(max_examples=N, deadline=None, derandomize=not LONG,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30))
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=12))
documents = st.recursive(scalars, lambda kids: st.one_of(st.lists(kids, max_size=5),
                                                         st.dictionaries(st.text(max_size=10), kids, max_size=5)),
                         max_leaves=30)
rig_keys = st.fixed_dictionaries({}, optional={
    "family": scalars, "tag_size_m": numbers, "links": documents, "camera": documents, "machine": scalars,
    "detector": st.dictionaries(st.sampled_from(["quad_decimate", "nthreads", "backend", "quad_sigma"]), scalars),
    "filter": documents, "reference": documents, "forward": scalars})
machine_keys = st.fixed_dictionaries({"name": scalars}, optional={
    "boom_m": numbers, "stick_m": numbers, "bucket_m": numbers, "boom_foot": documents, "limits_deg": documents,
    "marker_offsets_deg": documents, "body": documents})


def _dump(doc) -> str:
    try:
        return yaml.safe_dump(doc)
    except yaml.YAMLError:
        return json.dumps(doc, default=str)


@SETTINGS
@given(doc=st.one_of(documents, machine_keys))
def test_machine_loader_only_raises_input_error(tmp_path_factory, doc):
    from sitepose.io.machines import load_machine

    p = tmp_path_factory.mktemp("m") / "m.yaml"
    p.write_text(_dump(doc))
    try:
        g = load_machine(p)
    except InputError as exc:
        assert str(p) in str(exc)
    else:
        assert np.isfinite([g.boom_m, g.stick_m, g.bucket_m]).all()


@SETTINGS
@given(doc=st.one_of(documents, rig_keys))
def test_rig_loader_only_raises_input_error(tmp_path_factory, doc):
    from sitepose.markers.rig import load_rig

    p = tmp_path_factory.mktemp("r") / "rig.yaml"
    p.write_text(_dump(doc))
    try:
        load_rig(p)
    except InputError as exc:
        assert str(p) in str(exc)


@SETTINGS
@given(data=st.binary(max_size=3000), suffix=st.sampled_from([".png", ".jpg", ".mp4", ".avi", ".yaml", ".json"]))
def test_random_bytes_readers(tmp_path_factory, data, suffix):
    from sitepose.io.config import load_json_file, load_yaml_file
    from sitepose.io.video import open_source, read_image

    p = tmp_path_factory.mktemp("b") / f"f{suffix}"
    p.write_bytes(data)
    for reader in (read_image, load_yaml_file, load_json_file, lambda q: list(open_source(q))):
        try:
            reader(p)
        except InputError as exc:
            assert str(p) in str(exc) or p.name in str(exc)


@SETTINGS
@given(sigma=numbers, boom=numbers, samples=st.integers(-5, 10**10))
def test_tip_error_options(sigma, boom, samples):
    r = CliRunner().invoke(app, ["machine", "tip-error", "--sigma-deg", str(sigma), "--boom-deg", str(boom),
                                 "--samples", str(min(samples, 10**10))])
    assert r.exit_code in (0, 2) and "Traceback" not in r.output
    if r.exit_code:
        assert r.output.startswith("error: --")


@pytest.mark.skipif(not LONG, reason="SITEPOSE_FUZZ=long")
@settings(max_examples=60, deadline=None)
@given(doc=st.one_of(documents, rig_keys))
def test_markers_track_on_random_rigs(tmp_path_factory, doc):
    from .corpus import valid_inputs

    root = tmp_path_factory.mktemp("t")
    valid = valid_inputs(root)
    rig = root / "rig.yaml"
    rig.write_text(_dump(doc))
    r = CliRunner().invoke(app, ["markers", "track", str(valid["frames"]), "--rig", str(rig), "--out",
                                 str(root / "o.jsonl")])
    assert r.exit_code in (0, 1, 2) and "Traceback" not in r.output and "internal error" not in r.output
