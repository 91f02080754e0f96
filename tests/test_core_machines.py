import pytest

from sitepose.errors import InputError
from sitepose.io.machines import load_machine


def _write(tmp_path, text):
    p = tmp_path / "m.yaml"
    p.write_text(text)
    return p


def test_machine_file_loads(tmp_path):
    p = _write(tmp_path, "name: mini\nboom_m: 2\nstick_m: 1.2\nbucket_m: 0.5\nlimits_deg: {boom: [-30, 60]}\n")
    g = load_machine(p)
    assert g.name == "mini" and g.stick_m == 1.2


@pytest.mark.parametrize(("text", "message"), [
    ("name: a\nboom_m: -2\nstick_m: 1\nbucket_m: 1\n", "boom_m: Input should be greater than 0"),
    ("name: a\nboom_m: 2\nstick_m: 1\n", "bucket_m: Field required"),
    ("name: a\nboom_m: 2\nstick_m: 1\nbucket_m: 1\nbom_m: 3\n", "bom_m: Extra inputs are not permitted"),
    ("name: a\nboom_m: 2\nstick_m: 1\nbucket_m: 1\nlimits_deg: {boom: [60, -30]}\n", "limits_deg.boom"),
    ("name: [a\n", "not valid YAML"),
    ("- 1\n- 2\n", "expected a mapping"),
])
def test_bad_machine_file_names_file_and_key(tmp_path, text, message):
    p = _write(tmp_path, text)
    with pytest.raises(InputError) as info:
        load_machine(p)
    assert str(p) in str(info.value) and message in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_machine():
    with pytest.raises(InputError, match="no such machine file or preset"):
        load_machine("no-such-machine")
