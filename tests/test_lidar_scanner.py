"""Scanner model and simulator: beam table, timing, resolution table, ray casting with exact truth."""

import numpy as np
import pytest

from sitepose.errors import InputError
from sitepose.lidar.scanner import (
    FIRING_S,
    SEQUENCE_S,
    VLP16_ELEVATION_DEG,
    Vlp16Mount,
    beam_directions_sensor,
    resolution_table,
)
from sitepose.studies.lidar_scene import LABELS, LidarScene, random_scene, simulate_update


def test_beam_table_and_timing():
    assert sorted(VLP16_ELEVATION_DEG) == list(range(-15, 16, 2))
    d = beam_directions_sensor(np.zeros(16), np.arange(16))
    np.testing.assert_allclose(np.degrees(np.arcsin(d[:, 2])), VLP16_ELEVATION_DEG, atol=1e-9)
    assert np.isclose(16 * FIRING_S, 36.864e-6) and SEQUENCE_S == 55.296e-6
    m = Vlp16Mount(spin_hz=20, update_s=2.4)
    assert m.azimuth_step_deg == pytest.approx(0.398, abs=1e-3)       # the study's 0.4 deg vertical resolution
    assert m.lines_per_update == 768
    rays = m.rays()
    assert len(rays) == m.firings_per_update
    np.testing.assert_allclose(np.linalg.norm(rays.directions, axis=1), 1, atol=1e-12)
    # laser k of a sequence fires k * 2.304 us after laser 0; the stepper turns half a revolution per update
    np.testing.assert_allclose(rays.t_s[1] - rays.t_s[0], FIRING_S)
    assert rays.stepper_rad[-1] == pytest.approx(np.pi, abs=1e-3)


def test_sideways_mount_sweeps_vertical_planes():
    rays = Vlp16Mount().rays()
    # the 0-deg-elevation laser (id 14 is -1 deg, id 1 is +1 deg) at the first instants sweeps the y-z plane
    first = (rays.t_s < 0.05) & (rays.laser == 1)             # one sensor revolution: the stepper turns 3.75 deg
    d = rays.directions[first]
    assert np.abs(d[:, 0]).max() < np.sin(np.radians(1 + 3.75))   # x ~ sin(elevation + stepper angle)
    assert d[:, 2].min() < -0.9 and d[:, 2].max() > 0.9        # the line goes from straight down to straight up


def test_resolution_table_matches_study_where_it_is_consistent():
    rows = resolution_table(20.0)
    by_t = {r["update_s"]: r for r in rows}
    assert by_t[2.4]["vertical_deg_model"] == pytest.approx(0.4, abs=0.01)
    for r in rows:
        assert r["horizontal_deg_from_study_lines"] == pytest.approx(r["horizontal_deg_study"], abs=0.01)
        assert r["horizontal_deg_model"] == pytest.approx(180 / r["lines_model"], abs=1e-3)
    assert by_t[2.5]["implied_spin_hz"] < 14 and all(18.5 < r["implied_spin_hz"] <= 20 for r in rows
                                                     if r["update_s"] != 2.5)
    with pytest.raises(InputError):
        Vlp16Mount(spin_hz=40)


def test_flat_ground_ranges_are_exact():
    scene = LidarScene(excavators=(), robot=False, slope_deg=0.0, extent_m=30)
    u = simulate_update(scene, Vlp16Mount(update_s=0.3), rng=0, n_slices=1, noise_m=0.0, dropout=0.0)
    assert (u.labels == LABELS["ground"]).all() and len(u.points_m) > 10000
    np.testing.assert_allclose(u.points_m[:, 2], 0.0, atol=0.002)     # 2 mm range quantisation
    r = np.linalg.norm(u.points_m, axis=1)
    assert r.max() <= 100.0


def test_scene_truth_labels_and_noise():
    scene = random_scene(3, n_excavators=2)
    u = simulate_update(scene, rng=3, n_slices=2)
    assert len(u.points_m) > 150_000
    counts = np.bincount(u.labels, minlength=5)
    assert counts[LABELS["excavator"]] > 2000 and counts[LABELS["target"]] > 50 and counts[LABELS["scanner"]] > 0
    assert {m["tool"] for m in u.truth["excavators"]} == {"bucket", "gripper"}
    for m in u.truth["excavators"]:
        assert m["end_effector_m"][2] > 0.2 and m["n_points"] > 500
    for d in u.truth["distances"]:
        assert d["d1_m"] > 0 and d["d2_m"] > 0 and d["d3_m"] >= 0
    # same seed, same update
    v = simulate_update(scene, rng=3, n_slices=2)
    np.testing.assert_array_equal(u.points_m, v.points_m)


def test_mount_transform_agrees_with_the_ray_model_and_inverts():
    from sitepose.lidar.scanner import VLP16_VERTICAL_OFFSET_M

    m = Vlp16Mount(update_s=1.2, height_m=0.8, stepper_start_rad=0.3)
    t0 = 2.5
    rays = m.rays(t0_s=t0)
    sel = np.arange(0, len(rays), 997)
    r = np.random.default_rng(0).uniform(0.5, 60, len(sel))
    scan = rays.origins_m[sel] + r[:, None] * rays.directions[sel]
    # the same returns as the sensor reports them: along its beam, from its laser's vertical offset
    az = 2 * np.pi * m.spin_hz * rays.t_s[sel]
    sensor = beam_directions_sensor(az, rays.laser[sel]) * r[:, None]
    sensor[:, 2] += VLP16_VERTICAL_OFFSET_M[rays.laser[sel]]
    np.testing.assert_allclose(m.sensor_to_scan(sensor, t0 + rays.t_s[sel]), scan, atol=1e-9)
    np.testing.assert_allclose(m.scan_to_sensor(scan, t0 + rays.t_s[sel]), sensor, atol=1e-9)


def test_sideways_packets_assemble_into_the_simulated_updates():
    from sitepose.lidar.io import assemble_sideways
    from sitepose.lidar.velodyne import DecodedPoints
    from sitepose.lidar.workspace import process_update

    m = Vlp16Mount(update_s=2.4)
    scene = random_scene(5, n_excavators=2)
    ups = [simulate_update(scene, m, rng=5, t0_s=k * m.update_s, n_slices=2) for k in range(2)]

    def chunks():
        # what the sensor sends: its own frame, absolute firing times, in 0.1 s messages (10 Hz VelodyneScan)
        for k, u in enumerate(ups):
            t = k * m.update_s + u.t_s
            xyz = m.scan_to_sensor(u.points_m, t)
            for lo in np.arange(0, m.update_s, 0.1):
                s = (u.t_s >= lo) & (u.t_s < lo + 0.1)
                n = int(s.sum())
                z = np.zeros(n)
                yield f"msg {k}/{lo:.1f}", DecodedPoints(xyz[s], z + 7, z, z, z, z.astype(int), z.astype(int),
                                                         z.astype(int), t[s]), ""
            if k == 0:
                yield "corrupt", None, "corrupt: bad packet"

    out = list(assemble_sideways(chunks(), m, t0_s=0.0))
    # the bad message is passed on at once; an update is complete when the first return of the next arrives
    assert [u.points_m is None for u in out] == [True, False, False] and out[0].error == "corrupt: bad packet"
    assert [u.index for u in out] == [0, 1, 2]
    assert "partial" in out[2].name and out[2].t_s == pytest.approx(m.update_s, abs=0.01)   # its first return
    assert out[1].t_start_s >= 0.0 and out[1].t_end_s < m.update_s <= out[2].t_start_s
    for u, ref in zip(out[1:], ups):
        np.testing.assert_allclose(u.points_m[:, :3], ref.points_m, atol=1e-9)
        assert np.all(u.points_m[:, 3] == 7)
    r = process_update(out[1].points_m)
    assert len(r.excavators) == 2
