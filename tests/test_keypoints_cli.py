from pathlib import Path

from typer.testing import CliRunner

from sitepose.cli.main import app

DATA = Path(__file__).parent / "data" / "keypoints"


def test_train_detector_alone_needs_init_and_says_so_before_training(tmp_path):
    r = CliRunner().invoke(app, ["keypoints", "train", "--data", str(DATA / "site"), "--out", str(tmp_path / "m.pt"),
                                 "--parts", "detector", "--detector-steps", "1"])
    assert r.exit_code == 2 and "--init" in r.output
    assert not list(tmp_path.iterdir())  # nothing trained, nothing written


def test_finetune_needs_init_and_an_unknown_detector_config_is_refused(tmp_path):
    base = ["keypoints", "train", "--data", str(DATA / "site"), "--out", str(tmp_path / "m.pt"), "--steps", "1"]
    r = CliRunner().invoke(app, [*base, "--finetune"])
    assert r.exit_code == 2 and "--init" in r.output
    r = CliRunner().invoke(app, [*base, "--detector-config", "huge"])
    assert r.exit_code == 2 and "--detector-config" in r.output
    assert not list(tmp_path.iterdir())
