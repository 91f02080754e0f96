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


def test_lifting_trains_with_the_2d_error_model_measured_on_annotated_images(tmp_path):
    import numpy as np

    from sitepose.keypoints.modelfile import load_model

    out = tmp_path / "m.pt"
    r = CliRunner().invoke(app, ["keypoints", "train", "--data", str(DATA / "site"), "--out", str(out),
                                 "--parts", "lifting", "--init", "compact", "--noise-from", str(DATA / "site"),
                                 "--lifting-samples", "1500", "--threads", "1"])
    assert r.exit_code == 0, r.output
    meta = load_model(out).meta
    noise = meta["noise_model"]
    assert meta["train"]["lifting"]["noise"] == noise
    assert meta["train"]["lifting"]["noise_from"] == [str(DATA / "site")]
    assert np.all((np.array(noise["sigma_frac"]) > 0) & (np.array(noise["sigma_frac"]) < 0.05))
    assert 0 <= noise["outlier_rate"] <= 1
    assert {"midsize-20t", "kuka-kr120"} <= set(meta["train"]["lifting"]["machines"])  # --init's machines kept
