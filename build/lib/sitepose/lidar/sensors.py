"""Which Velodyne sent these packets, their times on the sensor's own clock, and their points.

The sensor is read from each packet's factory bytes (byte 1204: return mode 0x37 strongest, 0x38 last, 0x39 dual;
byte 1205: product 0x21 HDL-32E, 0x22 VLP-16, 0x24 Puck Hi-Res, 0x28 VLP-32C) and checked against the packets'
own timestamps: a packet covers a fixed firing time per model and mode (VLP-16 1327.104 us strongest, 663.552 us
dual; VLP-32C 663.552 / 331.776 us; HDL-32E 552.96 / 276.48 us), so a product byte that contradicts the packet
rate, an unknown product or return mode, or packets of two sensors mixed are refused with one line instead of a
silent misdecode.

Decoders, measured on the shared real VLP-16 bag and a public VLP-16 pcap (benchmarks/lidar_decoders.py, results in
benchmarks/results/lidar_decoders.json): this project's VLP-16 decoder (:func:`sitepose.lidar.velodyne.decode_vlp16`)
and the maintained ``velodyne-decoder`` package give the same points (median 0.6-1.0 mm apart, at most 4 mm: this
one rounds azimuths to the packet's 0.01 deg as nebula does) and the same sensor-clock times (0.24 us), equally close
to nebula's reference; the package is 1.2-1.5 x faster (0.12-0.14 against 0.17-0.18 ms per packet). The VLP-16 stays
with this decoder: it needs no optional package and gives nebula's dual-return types and channel numbers, which
the tests check against nebula's cloud. The 32-laser sensors and the Puck Hi-Res go through ``velodyne-decoder``
(its bundled calibrations; optional extra ``sitepose[lidar]``), which this project does not re-write.

Time: a packet's bytes 1200-1203 are microseconds past the hour on the sensor's clock (GPS-disciplined where it has a
GPS, else free-running); the hour comes from the host's capture time, chosen once per stream as the one that puts
the sensor's time nearest the host's, and unwrapped from there (a stream that crosses an hour stays continuous).
Each point's time is its packet's time plus its firing offset.

References
----------
Velodyne LiDAR: VLP-16 User Manual 63-9243 Rev. E (9.3 packet format, 9.5 timing); VLP-32C User Manual 63-9325
Rev. B; HDL-32E User Manual 63-9113 Rev. M; Puck Hi-Res User Manual 63-9318 Rev. A.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.errors import InputError
from sitepose.lidar.velodyne import PACKET_BYTES, DecodedPoints, decode_vlp16

__all__ = ["SENSORS", "SensorSpec", "decode_packets", "identify_sensor", "packet_times_s", "sensor_by_name"]

RETURN_MODES = {0x37: "strongest", 0x38: "last", 0x39: "dual"}


@dataclass(frozen=True)
class SensorSpec:
    """A supported sensor: name, product byte, lasers, and the firing time one packet covers (single return)."""

    name: str
    product: int
    lasers: int
    packet_s: float
    vd_model: str             # velodyne-decoder's Model name


SENSORS = (
    SensorSpec("VLP-16", 0x22, 16, 24 * 55.296e-6, "VLP16"),
    SensorSpec("Puck Hi-Res", 0x24, 16, 24 * 55.296e-6, "PuckHiRes"),
    SensorSpec("VLP-32C", 0x28, 32, 12 * 55.296e-6, "VLP32C"),
    SensorSpec("HDL-32E", 0x21, 32, 12 * 46.08e-6, "HDL32E"),
)
_BY_PRODUCT = {s.product: s for s in SENSORS}
_OTHER_PRODUCTS = {0x31: "Velarray", 0xA1: "VLS-128", 0x61: "Alpha Prime"}


def sensor_by_name(name: str) -> SensorSpec:
    """The spec of ``name`` (case and punctuation ignored: "vlp16", "VLP-16", "puck-hi-res", "hdl32e")."""
    key = "".join(c for c in name.lower() if c.isalnum())
    for s in SENSORS:
        if "".join(c for c in s.name.lower() if c.isalnum()) == key:
            return s
    raise InputError(f"--sensor: {name!r} is not a supported sensor; use one of {', '.join(s.name for s in SENSORS)}")


def _sensor_us(packets: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(packets[:, 1200:1204]).view("<u4").ravel().astype(np.int64)


def packet_period_s(spec: SensorSpec, mode: int) -> float:
    """Firing time one packet covers: half of it in dual mode (each firing fills two blocks)."""
    return spec.packet_s / (2 if mode == 0x39 else 1)


def identify_sensor(packets, sensor: str | None = None, *, source: str = "packets") -> tuple[SensorSpec, str]:
    """(spec, return mode name) of data packets (P, 1206), or InputError naming what is wrong.

    ``sensor`` (a name from :data:`SENSORS`) overrides the product byte, for a sensor whose firmware writes a wrong
    one; the packet rate is checked against whichever sensor is used.
    """
    pk = np.asarray(packets, np.uint8).reshape(-1, PACKET_BYTES)
    modes, products = np.unique(pk[:, 1204]), np.unique(pk[:, 1205])
    if len(modes) != 1 or int(modes[0]) not in RETURN_MODES:
        raise InputError(f"{source}: return mode byte {', '.join(f'0x{m:02x}' for m in modes)}: not one of "
                         "0x37 (strongest), 0x38 (last), 0x39 (dual)")
    mode = int(modes[0])
    if sensor:
        spec = sensor_by_name(sensor)
    else:
        if len(products) != 1:
            raise InputError(f"{source}: packets of several sensors mixed (product bytes "
                             f"{', '.join(f'0x{p:02x}' for p in products)}); give --topic or split the capture")
        prod = int(products[0])
        if prod not in _BY_PRODUCT:
            other = _OTHER_PRODUCTS.get(prod, "unknown")
            raise InputError(f"{source}: product byte 0x{prod:02x} ({other}): unsupported sensor; supported: "
                             + ", ".join(f"{s.name} (0x{s.product:02x})" for s in SENSORS))
        spec = _BY_PRODUCT[prod]
    us = _sensor_us(pk)
    if len(us) >= 3:
        step = np.diff(us) % 3_600_000_000
        step = step[(step > 0) & (step < 100_000)]            # packets lost or reordered do not count
        if len(step):
            seen = float(np.median(step)) * 1e-6
            want = packet_period_s(spec, mode)
            if abs(seen - want) > 0.03 * want:
                fits = [s.name for s in SENSORS if abs(seen - packet_period_s(s, mode)) <= 0.03 * seen]
                hint = (f"; they fit {' or '.join(fits)}: give --sensor if that is the sensor" if fits else "")
                raise InputError(f"{source}: {'--sensor' if sensor else 'product byte'} says {spec.name} "
                                 f"({want * 1e6:.0f} us per {RETURN_MODES[mode]}-return packet) but the packets are "
                                 f"{seen * 1e6:.0f} us apart on the sensor clock: not decoded{hint}")
    return spec, RETURN_MODES[mode]


def packet_times_s(packets, host_s, offset_s: float | None = None) -> tuple[np.ndarray, float]:
    """Each packet's time (P,) on the sensor clock, seconds since the epoch, and the sensor-minus-host offset used.

    The packet's microseconds past the hour give the time within the hour; the hour is the one that puts the
    packet nearest ``host_s + offset_s``. ``offset_s`` None: the offset of the first packet, wrapped into
    [-30, 30) minutes (a stream passes the returned offset on to its next chunk, so its hours stay continuous).
    """
    pk = np.asarray(packets, np.uint8).reshape(-1, PACKET_BYTES)
    host = np.asarray(host_s, float).reshape(len(pk))
    s = _sensor_us(pk) * 1e-6
    if offset_s is None:
        offset_s = float((s[0] - host[0] % 3600.0 + 1800.0) % 3600.0 - 1800.0) if len(pk) else 0.0
    hour = np.round((host + offset_s - s) / 3600.0) * 3600.0
    return hour + s, offset_s


def decode_packets(packets, host_s, *, sensor: str | None = None, offset_s: float | None = None,
                   source: str = "packets", min_range_m: float = 0.3) -> tuple[DecodedPoints, SensorSpec, float]:
    """Points of data packets (P, 1206) with per-point times on the sensor clock (epoch s).

    Returns (points, sensor spec, sensor-minus-host offset); see :func:`identify_sensor`, :func:`packet_times_s`.
    """
    pk = np.asarray(packets, np.uint8).reshape(-1, PACKET_BYTES)
    spec, _ = identify_sensor(pk, sensor, source=source)
    t_packet, offset_s = packet_times_s(pk, host_s, offset_s)
    if spec.name == "VLP-16":
        return decode_vlp16(pk, t_packet, min_range_m=min_range_m), spec, offset_s
    return _decode_with_velodyne_decoder(pk, t_packet, spec, min_range_m, source), spec, offset_s


def _decode_with_velodyne_decoder(pk, t_packet, spec, min_range_m, source) -> DecodedPoints:
    try:
        import velodyne_decoder as vd
    except ImportError:
        raise InputError(f"{source}: {spec.name} packets need the velodyne-decoder package (pip install "
                         "'sitepose[lidar]')") from None
    cfg = vd.Config(model=getattr(vd.Model, spec.vd_model), min_range=min_range_m)
    # The packets' sensor-clock times are passed as their host stamps: the package's own hour resolution then
    # agrees with ours, and its per-point times count from the scan's stamp (its last packet).
    pv = vd.PacketVector([vd.VelodynePacket(float(t), p.tobytes()) for t, p in zip(t_packet, pk)])
    try:
        stamp, pts = vd.ScanDecoder(cfg).decode(pv)
    except RuntimeError as exc:
        raise InputError(f"{source}: {spec.name}: {exc}") from None
    pts = np.asarray(pts, float)
    xyz = pts[:, :3]
    dist = np.linalg.norm(xyz, axis=1)
    ring = pts[:, 6].astype(np.int16)
    return DecodedPoints(xyz, pts[:, 3].astype(np.uint8), dist, np.arctan2(-xyz[:, 1], xyz[:, 0]) % (2 * np.pi),
                         np.arcsin(np.clip(xyz[:, 2] / np.maximum(dist, 1e-9), -1, 1)), ring, ring,
                         pts[:, 7].astype(np.int16), stamp.device + pts[:, 4])
