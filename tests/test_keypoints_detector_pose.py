"""The pose detector: each machine's keypoint offsets from its centre (CenterNet multi-pose), an auxiliary task."""

from pathlib import Path

import numpy as np
import pytest
import torch

from sitepose.keypoints.dataset import DetectorSampler, letterbox_transform, load_coco
from sitepose.keypoints.hourglass import HourglassConfig, StackedHourglass, grow_outputs
from sitepose.keypoints.modelfile import KeypointModel
from sitepose.keypoints.predict import Predictor, decode_detections
from sitepose.keypoints.train import DETECTOR_CONFIGS, detector_loss, train_network

DATA = Path(__file__).parent / "data" / "keypoints"


def test_pose_targets_decode_back_to_the_annotated_keypoints():
    recs = load_coco(DATA / "multi")
    s = DetectorSampler(recs, 128, augment=False, pose=True)
    plain = DetectorSampler(recs, 128, augment=False)
    for i, rec in enumerate(s.records):
        _, target, mask = s[i]
        _, t3, m3 = plain[i]
        assert target.shape == (11, 32, 32) and mask.shape == (5, 32, 32)
        np.testing.assert_array_equal(target[:3], t3)     # the box targets do not change
        np.testing.assert_array_equal(mask[0], m3)
        dets = decode_detections(target, letterbox_transform(rec.width_px, rec.height_px, 128), 128, 0.5)
        assert len(dets) >= len(rec.annotations)   # a centre on a half pixel gives two equal peaks
        for a in rec.annotations:
            d = min(dets, key=lambda d: np.abs(d.bbox_px - a.bbox_px).sum())
            np.testing.assert_allclose(d.bbox_px, a.bbox_px, atol=0.05)
            v = a.keypoints[:, 2] > 0
            np.testing.assert_allclose(d.keypoints_px[v], a.keypoints[v, :2], atol=0.05)


def test_flipped_pose_targets_mirror_the_offsets():
    recs = load_coco(DATA / "site")
    s = DetectorSampler(recs, 128, augment=True, pose=True, seed=0)
    seen = 0
    for i in range(len(s)):
        for epoch in range(6):
            s.epoch = epoch
            _, target, mask = s[i]
            a = s.records[i].annotations[0]
            iy, ix = np.unravel_index(np.argmax(target[0]), target[0].shape)
            off = target[3:, iy, ix].reshape(4, 2)
            true = a.keypoints[:, :2] - (np.array(a.bbox_px[:2]) + np.array(a.bbox_px[2:]) / 2 - 0.5)
            v = (a.keypoints[:, 2] > 0) & (mask[1:, iy, ix] > 0)
            # scale and shift change the offsets' length only in px, not as a fraction of the box: the x sign
            # tells whether this sample was mirrored
            ratio = off[v] * max(a.bbox_px[2:]) / np.where(np.abs(true[v]) > 1, true[v], np.nan)
            sx = np.nanmedian(ratio[:, 0])
            assert np.nanmax(np.abs(np.abs(ratio) - 1)) < 0.02 and np.nanmedian(ratio[:, 1]) == pytest.approx(1, 0.02)
            seen |= 1 << int(sx < 0)
    assert seen == 3  # both mirrored and unmirrored samples were drawn


def test_detector_loss_supervises_the_offsets_only_where_masked():
    target = torch.rand(2, 11, 8, 8)
    mask = torch.zeros(2, 5, 8, 8)
    mask[:, :, 3:5, 3:5] = 1
    mask[:, 4] = 0                                   # keypoint 3 unlabelled
    perfect = target[:, None].repeat(1, 2, 1, 1, 1)
    assert float(detector_loss(perfect, target, mask)) == 0.0
    wrong = perfect.clone()
    wrong[:, :, 9:] += 1.0                           # the unlabelled keypoint's offsets
    wrong[:, :, 3:9, :2] += 1.0                      # others, outside the mask
    assert float(detector_loss(wrong, target, mask)) == 0.0
    wrong[:, :, 3, 3, 3] += 1.0
    assert float(detector_loss(wrong, target, mask)) > 0.0
    # Without offsets the loss is the box loss it was (a 3-channel target and a (B, H, W) mask).
    assert float(detector_loss(perfect[:, :, :3], target[:, :3], mask[:, 0])) == 0.0


def test_grown_detector_first_computes_what_its_source_does():
    torch.manual_seed(0)
    small = HourglassConfig("d", n_stacks=2, channels=16, input_px=64, n_keypoints=3, depth=2)
    src = StackedHourglass(small).eval()
    big = grow_outputs(src, StackedHourglass(HourglassConfig("d", n_stacks=2, channels=16, input_px=64,
                                                             n_keypoints=11, depth=2))).eval()
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        a, b = src(x), big(x)
    torch.testing.assert_close(b[:, :, :3], a)
    assert float(b[:, :, 3:].abs().max()) == 0.0
    with pytest.raises(ValueError, match="cannot hold"):
        grow_outputs(big, StackedHourglass(small))
    # Fine-tuning a 3-output detector into one with offsets starts from its weights.
    pose = HourglassConfig("d", n_stacks=2, channels=16, input_px=64, n_keypoints=11, depth=2)
    _, rep = train_network(load_coco(DATA / "multi"), pose, kind="detector", steps=2, batch=2, init=src)
    assert rep.steps == 2 and np.isfinite(rep.losses).all()
    assert DETECTOR_CONFIGS["pose"].n_keypoints == 11


class _GradientDetector(torch.nn.Module):
    """A stand-in detector whose outputs follow the image exactly under a mirror: the centre heatmap is the pooled
    green channel, and every keypoint's x offset is the horizontal gradient of the pooled red channel (odd under a
    mirror), its y offset the vertical one."""

    def __init__(self):
        super().__init__()
        self.config = HourglassConfig("grad", n_stacks=1, channels=8, input_px=128, n_keypoints=11, depth=2)

    def forward(self, x):
        g, r = (torch.nn.functional.avg_pool2d(x[:, c:c + 1], 4) for c in (1, 0))
        gx = torch.nn.functional.pad(r[..., :, 2:] - r[..., :, :-2], (1, 1, 0, 0)) * 5
        gy = torch.nn.functional.pad(r[..., 2:, :] - r[..., :-2, :], (0, 0, 1, 1)) * 5
        size = torch.full_like(g, np.log(0.3))
        return torch.cat([g, size, size] + [gx, gy] * 4, 1)[:, None]


def test_flip_test_mirrors_the_detector_offsets_back():
    yy, xx = np.mgrid[0:128, 0:128]
    img = np.zeros((128, 128, 3))
    img[..., 1] = np.exp(-((xx - 50) ** 2 + (yy - 70) ** 2) / (2 * 8.0**2))
    img[..., 2] = np.exp(-((xx - 62) ** 2 + (yy - 60) ** 2) / (2 * 12.0**2))    # red (BGR)
    img = (img * 255).astype(np.uint8)
    model = KeypointModel(StackedHourglass(HourglassConfig("tiny")).eval(), _GradientDetector().eval())
    single = Predictor(model, flip_test=False, backend="torch").detect(img)[0]
    fused = Predictor(model, flip_test=True, backend="torch").detect(img)[0]
    centre = single.bbox_px[:2] + single.bbox_px[2:] / 2 - 0.5
    assert np.abs(single.keypoints_px - centre).min() > 1.0                      # the offsets are not zero
    np.testing.assert_allclose(fused.keypoints_px, single.keypoints_px, atol=0.3)

