"""The truth is true: stored 3D keypoints project onto the stored 2D ones, visibility follows the depth buffer,
keypoints land on the rendered machine, the same seed gives identical files, and pycocotools reads and scores it."""

import itertools
import json

import numpy as np
import pytest
from pycocotools import mask as mask_util
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import forward_kinematics
from sitepose.errors import InputError
from sitepose.io.machines import load_machine
from sitepose.synthetic.images import SynthOptions, generate_image, parse_range, parse_size, write_dataset
from sitepose.synthetic.render import SceneRenderer


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    opts = SynthOptions(machines=(1, 3), hard_prob=0.5, width_px=224, height_px=160)
    path = write_dataset(out / "a", 10, opts, seed=7, workers=1)
    return out, path, opts


def test_projection_of_stored_3d_keypoints_gives_stored_2d(dataset):
    _, path, _ = dataset
    coco = json.loads(path.read_text())
    images = {im["id"]: im for im in coco["images"]}
    assert len(coco["annotations"]) >= 10
    for a in coco["annotations"]:
        im = images[a["image_id"]]
        cam = PinholeCamera.from_dict(im["camera"])
        kc = np.array(a["keypoints_cam_m"])
        uv = cam.project(kc)
        kp = np.array(a["keypoints"]).reshape(4, 3)
        vis = kp[:, 2] > 0
        assert np.allclose(uv[vis], kp[vis, :2], atol=1e-6)
        assert np.array_equal(kp[:, 2], a["visibility"])
        # camera frame -> world with the stored extrinsics; machine frame -> world with the stored machine pose
        wfc = np.array(im["world_from_camera"])
        assert np.allclose(kc @ wfc[:3, :3].T + wfc[:3, 3], a["keypoints_world_m"], atol=1e-9)
        g = load_machine(a["machine"])
        q = np.radians([a["joint_angles_deg"][k] for k in ("swing", "boom", "stick", "bucket")])
        assert g.limits.contains(q, tol_rad=1e-9)
        wfm = np.array(a["world_from_machine"])
        assert np.allclose(forward_kinematics(g, q) @ wfm[:3, :3].T + wfm[:3, 3], a["keypoints_world_m"], atol=1e-9)
        # outside the image <=> v = 0 (points in front of the camera)
        col, row = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        inside = (col >= 0) & (col < cam.width_px) & (row >= 0) & (row < cam.height_px)
        assert np.array_equal(inside, vis) or not np.all(kc[:, 2] > 0)
        assert a["scale"] > 0 and a["area"] > 0 and len(a["bbox"]) == 4
        # every keypoint lies in the amodal box (corner convention: OpenCV x + 0.5), the MPII centre is its middle
        x0, y0, bw, bh = a["bbox_amodal"]
        if np.all(kc[:, 2] > 0.05):
            assert np.all((uv[:, 0] + 0.5 >= x0 - 1e-6) & (uv[:, 0] + 0.5 <= x0 + bw + 1e-6))
            assert np.all((uv[:, 1] + 0.5 >= y0 - 1e-6) & (uv[:, 1] + 0.5 <= y0 + bh + 1e-6))
        assert np.allclose(a["center_px"], [x0 + bw / 2 - 0.5, y0 + bh / 2 - 0.5])
        assert a["scale"] == pytest.approx(max(bw, bh) / 200)
        # visible keypoints lie in (or within 2 px of) the visible-mask box
        x0, y0, bw, bh = a["bbox"]
        for u, v, s in kp:
            if s == 2:
                assert x0 - 2 <= u + 0.5 <= x0 + bw + 2 and y0 - 2 <= v + 0.5 <= y0 + bh + 2
        # the camera stays clear of the arm: no bucket in the lens
        eye, kw = wfc[:3, 3], np.array(a["keypoints_world_m"])
        for p0, p1 in itertools.pairwise(kw):
            t = np.clip(np.dot(eye - p0, p1 - p0) / np.dot(p1 - p0, p1 - p0), 0, 1)
            assert np.linalg.norm(eye - (p0 + t * (p1 - p0))) > 1.0


def test_visibility_matches_depth_buffer_and_visible_keypoints_land_on_the_machine():
    opts = SynthOptions(machines=(1, 2), hard=("occlusion",), hard_prob=1.0, width_px=192, height_px=192)
    renderer = SceneRenderer(192, 192)
    counts = {0: 0, 1: 0, 2: 0}
    try:
        for i in range(8):
            _, _, anns, _, depth = generate_image(i, 11, opts, renderer)
            for a in anns:
                kp = np.array(a["keypoints"]).reshape(4, 3)
                kc = np.array(a["keypoints_cam_m"])
                tol = np.array(a["depth_tolerance_m"])
                mask = mask_util.decode(a["segmentation"]).astype(bool)
                for k in range(4):
                    v = int(kp[k, 2])
                    counts[v] += 1
                    if v == 0:
                        continue
                    c, r = round(kp[k, 0]), round(kp[k, 1])
                    if v == 2:
                        assert depth[r, c] >= kc[k, 2] - tol[k]
                        # a visible keypoint lies on (or within 2 px of) the machine's own rendered pixels
                        assert mask[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3].any()
                    else:
                        assert depth[r, c] < kc[k, 2] - tol[k]
    finally:
        renderer.close()
    assert counts[2] > 5 and counts[1] > 0  # occluders on purpose hide some keypoints


def test_same_seed_identical_files_other_seed_differs(dataset, tmp_path):
    out, path, opts = dataset
    again = write_dataset(tmp_path / "b", 10, opts, seed=7, workers=2)  # also: 2 processes == 1 process
    assert again.read_bytes() == path.read_bytes()
    for f in sorted((out / "a" / "images").iterdir()):
        assert (tmp_path / "b" / "images" / f.name).read_bytes() == f.read_bytes()
    other = write_dataset(tmp_path / "c", 2, opts, seed=8, workers=1)
    assert (tmp_path / "c" / "images" / "000000.png").read_bytes() != (out / "a" / "images" / "000000.png").read_bytes()
    assert json.loads(other.read_text())["annotations"][0]["keypoints"] != json.loads(path.read_text())[
        "annotations"][0]["keypoints"]


def test_pycocotools_loads_and_scores_ground_truth_perfectly(dataset):
    _, path, _ = dataset
    gt = COCO(str(path))
    assert gt.loadCats(1)[0]["keypoints"] == ["boom_foot", "boom_stick", "stick_bucket", "bucket_tip"]
    assert gt.loadCats(1)[0]["skeleton"] == [[1, 2], [2, 3], [3, 4]]
    dets = [{"image_id": a["image_id"], "category_id": 1, "keypoints": a["keypoints"], "score": 1.0}
            for a in gt.loadAnns(gt.getAnnIds()) if a["num_keypoints"] > 0]
    ev = COCOeval(gt, gt.loadRes(dets), "keypoints")
    ev.params.kpt_oks_sigmas = np.full(4, 0.08)
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    assert ev.stats[0] == pytest.approx(1.0)
    # and shifting every keypoint by 8 px makes it worse: the scoring sees the keypoints
    for d in dets:
        k = np.array(d["keypoints"], float).reshape(4, 3)
        k[:, :2] += 8.0
        d["keypoints"] = k.ravel().tolist()
    ev = COCOeval(gt, gt.loadRes(dets), "keypoints")
    ev.params.kpt_oks_sigmas = np.full(4, 0.08)
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    assert ev.stats[0] < 0.9


def test_lab_style_is_the_kuka_at_ten_metres(tmp_path):
    path = write_dataset(tmp_path, 3, SynthOptions(style="lab", hard=()), seed=1, workers=1)
    coco = json.loads(path.read_text())
    assert {a["machine"] for a in coco["annotations"]} == {"kuka-kr120"}
    assert all(im["camera_distance_m"] == pytest.approx(10.0) for im in coco["images"])


def test_distance_and_height_ranges_are_respected(tmp_path):
    opts = SynthOptions(distance_m=(20.0, 25.0), height_m=(4.0, 5.0), hard=())
    path = write_dataset(tmp_path, 4, opts, seed=2, workers=1)
    for im in json.loads(path.read_text())["images"]:
        assert 20.0 <= im["camera_distance_m"] <= 25.0
        assert 4.0 <= im["world_from_camera"][2][3] <= 5.0


def test_parsers_and_option_errors():
    assert parse_range("5-40", "d") == (5.0, 40.0) and parse_range("10", "d") == (10.0, 10.0)
    assert parse_range("1-3", "m", integer=True) == (1, 3)
    assert parse_size("256") == (256, 256) and parse_size("320x240") == (320, 240)
    for bad in ("40-5", "x", "", "-3"):
        with pytest.raises(InputError, match="d:"):
            parse_range(bad, "d")
    with pytest.raises(InputError, match="size"):
        parse_size("0x5")
    with pytest.raises(InputError, match="hard"):
        SynthOptions(hard=("fog",))
    with pytest.raises(InputError, match="style"):
        SynthOptions(style="moon")
    with pytest.raises(InputError, match="no such machine"):
        SynthOptions(presets=("no-such-machine",))


def test_cli_images_writes_dataset_and_reports_bad_input(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["synth", "images", "--n", "2", "--out", str(tmp_path / "d"), "--style", "lab",
                              "--seed", "3", "--size-px", "96x64", "--jobs", "1", "--format", "jpg", "--gripper", "1"])
    assert res.exit_code == 0, res.output
    coco = json.loads((tmp_path / "d" / "annotations.json").read_text())
    assert all(a["look"]["end_effector"] == "gripper" for a in coco["annotations"])
    assert len(coco["images"]) == 2 and coco["images"][0]["width"] == 96 and coco["images"][0]["height"] == 64
    assert (tmp_path / "d" / "images" / "000001.jpg").is_file()
    res = runner.invoke(app, ["synth", "images", "--n", "2", "--out", str(tmp_path / "e"), "--size-px", "big"])
    assert res.exit_code == 2 and "error: size" in res.output
    res = runner.invoke(app, ["synth", "images", "--n", "2", "--out", str(tmp_path / "e"), "--hard", "fog"])
    assert res.exit_code == 2 and "error: hard" in res.output
    res = runner.invoke(app, ["synth", "images", "--n", "0", "--out", str(tmp_path / "e")])
    assert res.exit_code == 2 and "--n" in res.output
    (tmp_path / "file").write_text("x")
    res = runner.invoke(app, ["synth", "images", "--n", "1", "--out", str(tmp_path / "file")])
    assert res.exit_code == 1 and "expected a folder" in res.output  # an output that cannot be written: exit 1


def test_hard_cases_recorded_match_the_effects_applied(dataset):
    _, path, _ = dataset
    coco = json.loads(path.read_text())
    seen = set()
    for im in coco["images"]:
        hard, eff = set(im["hard_cases"]), im["effects"]
        seen |= hard
        assert (eff["haze_per_m"] > 0) == ("haze" in hard)
        assert (eff["blur_px"] > 0) == ("blur" in hard)
        assert (eff["noise_sigma"] > 0) == ("noise" in hard)
        assert (eff["jpeg_quality"] > 0) == ("jpeg" in hard)
        assert (im["occluder"] is not None) == ("occlusion" in hard)
        if "low_sun" in hard:
            assert im["lighting"]["sun_elevation_deg"] <= 12.0 + 1e-9
        else:
            assert im["lighting"]["sun_elevation_deg"] >= 18.0 - 1e-9
    assert len(seen) >= 5  # with hard_prob 0.5 over 10 images most cases occur


def test_a_new_machine_model_from_yaml(tmp_path):
    yaml_path = tmp_path / "mini-3t.yaml"
    yaml_path.write_text(
        "name: mini-3t\nboom_m: 2.4\nstick_m: 1.3\nbucket_m: 0.6\nboom_foot: {x_m: 0.1, z_m: 0.9}\n"
        "limits_deg: {swing: [-180, 180], boom: [-30, 70], stick: [-150, -30], bucket: [-170, 30]}\n"
        "body: {track_length_m: 2.0, track_width_m: 1.5, track_height_m: 0.45, house_length_m: 1.6, "
        "house_width_m: 1.4, house_height_m: 0.6, cab_height_m: 1.2, link_width_m: 0.25, bucket_width_m: 0.5}\n")
    runner = CliRunner()
    res = runner.invoke(app, ["synth", "images", "--n", "3", "--out", str(tmp_path / "m"), "--machine", str(yaml_path),
                              "--jobs", "1", "--hard", "none", "--distance-m", "6-8"])
    assert res.exit_code == 0, res.output
    coco = json.loads((tmp_path / "m" / "annotations.json").read_text())
    g = load_machine(yaml_path)
    for a in coco["annotations"]:
        assert a["machine"] == "mini-3t" and a["machine_source"] == str(yaml_path)
        kp = np.array(a["keypoints_machine_m"])
        assert np.linalg.norm(kp[1] - kp[0]) == pytest.approx(2.4)
        assert np.linalg.norm(kp[3] - kp[2]) == pytest.approx(0.6)
        q = np.radians([a["joint_angles_deg"][k] for k in ("swing", "boom", "stick", "bucket")])
        assert g.limits.contains(q)
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nboom_m: -1\nstick_m: 1\nbucket_m: 1\n")
    res = runner.invoke(app, ["synth", "images", "--n", "1", "--out", str(tmp_path / "b"), "--machine", str(bad)])
    assert res.exit_code == 2 and "boom_m" in res.output


def test_former_option_names_still_work_for_one_release_with_a_warning(tmp_path):
    """``--preset``, ``--size``, ``--distance``: renamed ``--machine``, ``--size-px``, ``--distance-m``."""
    res = CliRunner().invoke(app, ["synth", "images", "--n", "1", "--out", str(tmp_path / "o"), "--preset=backhoe",
                                   "--size", "64", "--distance", "9-9", "--jobs", "1", "--hard", "none"])
    assert res.exit_code == 0, res.output
    for old, new in (("--preset", "--machine"), ("--size", "--size-px"), ("--distance", "--distance-m")):
        assert f"warning: sitepose synth images {old} is renamed {new}" in res.output
    a = json.loads((tmp_path / "o" / "annotations.json").read_text())["annotations"][0]
    assert a["machine"] == "backhoe"
    assert json.loads((tmp_path / "o" / "annotations.json").read_text())["images"][0]["width"] == 64


def test_sequences_fixed_camera_and_site_arm_follows_a_dig_cycle(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["synth", "images", "--n", "24", "--out", str(tmp_path / "s"), "--sequence", "12",
                              "--jobs", "1", "--size-px", "128", "--hard", "none", "--seed", "4"])
    assert res.exit_code == 0, res.output
    coco = json.loads((tmp_path / "s" / "annotations.json").read_text())
    ims = coco["images"]
    assert [im["sequence"] for im in ims] == [0] * 12 + [1] * 12 and [im["frame"] for im in ims] == list(range(12)) * 2
    mains = {a["image_id"]: a for a in coco["annotations"] if a["machine_id"] == 1}
    for seq in (0, 1):
        frames = ims[12 * seq:12 * seq + 12]
        assert all(im["world_from_camera"] == frames[0]["world_from_camera"] for im in frames)
        assert all(im["lighting"] == frames[0]["lighting"] for im in frames)
        anns = [mains[im["id"]] for im in frames if im["id"] in mains]
        assert len(anns) >= 10
        assert all(a["world_from_machine"] == anns[0]["world_from_machine"] for a in anns)
        q = np.array([[a["joint_angles_deg"][k] for k in ("swing", "boom", "stick", "bucket")] for a in anns])
        step = np.abs((np.diff(q, axis=0) + 180) % 360 - 180)
        assert step.max() > 1.0          # the arm moves ...
        assert np.ptp(q[:, 3]) > 30.0     # ... the bucket curls and opens over the cycle
    assert ims[0]["world_from_camera"] != ims[12]["world_from_camera"]  # a new sequence, a new camera
    with pytest.raises(InputError, match="sequence_frames"):
        SynthOptions(sequence_frames=1)


def test_other_machines_are_placed_in_view_beside_the_main_one():
    from sitepose.synthetic.excavator_scene import machine_keypoints_world
    from sitepose.synthetic.images import sample_scene

    opts = SynthOptions(machines=(2, 2), hard=())
    both, n = 0, 60
    for seed in range(n):
        scene = sample_scene(opts, seed)
        assert len(scene.machines) in (1, 2)
        cam_from_world = np.linalg.inv(scene.world_from_camera)
        in_view = 0
        for m in scene.machines:
            pw = machine_keypoints_world(m)
            pc = pw @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
            uv = scene.camera.project(pc)
            inside = (pc[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < 256) & (uv[:, 1] >= 0) & (uv[:, 1] < 256)
            in_view += bool(inside.any())
        both += in_view == 2
    assert both >= 0.85 * n  # without the placement rule: 14 of these 60


def test_around_placement_is_the_earlier_rule_and_bad_placement_is_refused():
    from sitepose.synthetic.images import sample_scene

    around = SynthOptions(machines=(2, 2), hard=(), placement="around")
    beside = SynthOptions(machines=(2, 2), hard=())
    far = [np.linalg.norm(sample_scene(o, 5).machines[-1].world_from_machine[:2, 3]) for o in (around, beside)]
    assert far[0] != far[1]  # a different rule, a different place
    one = SynthOptions(machines=(1, 1), hard=())
    np.testing.assert_array_equal(sample_scene(one, 3).world_from_camera,
                                  sample_scene(SynthOptions(machines=(1, 1), hard=(), placement="around"),
                                               3).world_from_camera)  # single machines: untouched
    with pytest.raises(InputError, match="placement"):
        SynthOptions(placement="anywhere")
