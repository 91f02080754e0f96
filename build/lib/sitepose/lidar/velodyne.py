"""Raw Velodyne VLP-16 packets to points: 1206-byte data packets, single or dual return, from ROS bags or pcap.

Written by hand before the maintained ``velodyne-decoder`` package was measured here: on the shared real bag the
two give the same points (within 4 mm) and times, and this one also gives nebula's return types and channels, so it
stays the VLP-16 decoder (:mod:`sitepose.lidar.sensors` sends the other sensors to that package). The layout and timing
follow the VLP-16 manual, the output convention (frame, fields, return types) follows the nebula driver, and a
test checks the result against nebula's own decoded cloud.

References
----------
Velodyne LiDAR, VLP-16 User Manual 63-9243 Rev. E, sections 9.3 (packet format), 9.5 (firing timing, azimuth
interpolation) and 9.6 (dual return).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitepose.errors import InputError
from sitepose.lidar.scanner import FIRING_S, SEQUENCE_S, VLP16_ELEVATION_DEG, VLP16_VERTICAL_OFFSET_M

__all__ = ["PACKET_BYTES", "RETURN_DUAL", "DecodedPoints", "decode_vlp16", "iter_pcap_packets", "read_pcap_packets"]

PACKET_BYTES = 1206
RETURN_STRONGEST, RETURN_LAST, RETURN_DUAL = 0x37, 0x38, 0x39
# Return types as nebula writes them (nebula_common ReturnType): LAST 1, STRONGEST 3, FIRST_WEAK 4, LAST_WEAK 5,
# IDENTICAL 6, FIRST_STRONGEST 9, LAST_STRONGEST 10. In a dual pair the other return of the two is the first.
RT_LAST, RT_STRONGEST, RT_FIRST_WEAK, RT_LAST_WEAK, RT_IDENTICAL, RT_FIRST_STRONGEST, RT_LAST_STRONGEST = (
    1, 3, 4, 5, 6, 9, 10)
BLOCK_S = 2 * SEQUENCE_S
# Channel = rank of the laser by elevation (0 = -15 deg), as nebula's ``channel`` field.
CHANNEL_OF_LASER = np.argsort(np.argsort(VLP16_ELEVATION_DEG))


@dataclass(frozen=True)
class DecodedPoints:
    """Decoded returns: xyz (N, 3) m in the sensor frame, and per point fields."""

    xyz_m: np.ndarray
    intensity: np.ndarray
    distance_m: np.ndarray
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    laser: np.ndarray
    channel: np.ndarray
    return_type: np.ndarray
    t_s: np.ndarray

    def __len__(self) -> int:
        return len(self.distance_m)


def decode_vlp16(packets, stamps_s=None, *, min_range_m: float = 0.3, max_range_m: float = 300.0,
                 vertical_offsets: bool = True) -> DecodedPoints:
    """Decode VLP-16 data packets (P, 1206) uint8; ``stamps_s`` (P,) the packets' times (s).

    Per-firing azimuths are interpolated between blocks (two blocks apart in dual-return mode). In dual mode the
    first block of a pair holds the last return and the second the strongest (or second strongest where the
    strongest is also the last); an identical pair gives one point of type IDENTICAL. ``vertical_offsets`` applies
    the manual's per-laser offsets along the spin axis (nebula's default calibration leaves them out).
    """
    pk = np.asarray(packets)
    if pk.ndim == 1:
        pk = pk[None]
    if pk.ndim != 2 or pk.shape[1] != PACKET_BYTES:
        raise InputError(f"packets: expected shape (P, {PACKET_BYTES}) uint8, got {pk.shape}")
    pk = pk.astype(np.uint8, copy=False)
    n = len(pk)
    stamps = np.zeros(n) if stamps_s is None else np.asarray(stamps_s, float).reshape(n)
    blocks = pk[:, :1200].reshape(n, 12, 100)
    flags = blocks[:, :, 0].astype(np.uint16) | (blocks[:, :, 1].astype(np.uint16) << 8)
    if np.any(flags != 0xEEFF):
        raise InputError("packets: a block does not start with the 0xFFEE flag: not VLP-16 data packets")
    mode = pk[:, 1204]
    dual = mode == RETURN_DUAL
    az = (blocks[:, :, 2].astype(np.int64) | (blocks[:, :, 3].astype(np.int64) << 8)).astype(float)  # 0.01 deg
    raw = blocks[:, :, 4:].reshape(n, 12, 32, 3)
    dist = (raw[..., 0].astype(np.int64) | (raw[..., 1].astype(np.int64) << 8)) * 0.002
    refl = raw[..., 2]
    # Azimuth gap to the next distinct block (two ahead in dual mode); the last block(s) reuse the previous gap.
    step = np.where(dual, 2, 1)[:, None]
    idx = np.arange(12)[None, :] + step
    nxt = np.take_along_axis(az, np.minimum(idx, 11), axis=1)
    gap = (nxt - az) % 36000.0
    last = idx > 11
    prev_gap = np.take_along_axis(gap, np.maximum(np.arange(12)[None, :] - step, 0), axis=1)
    gap = np.where(last, prev_gap, gap)
    j = np.arange(32)
    firing, dsr = j // 16, j % 16
    t_in_block = firing * SEQUENCE_S + dsr * FIRING_S                                    # (32,)
    # Rounded to the packet's 0.01 deg unit, as the Velodyne and nebula drivers do.
    azimuth = np.round(az[:, :, None] + gap[:, :, None] * t_in_block / BLOCK_S) % 36000.0   # (n, 12, 32)
    block_index = np.where(dual[:, None], np.arange(12)[None, :] // 2, np.arange(12)[None, :])
    t = stamps[:, None, None] + block_index[:, :, None] * BLOCK_S + t_in_block
    # Return types.
    rt = np.empty((n, 12, 32), np.int16)
    rt[~dual & (mode == RETURN_LAST)] = RT_LAST
    rt[~dual & (mode != RETURN_LAST)] = RT_STRONGEST
    keep = dist > 0
    if dual.any():
        d, f = dist[dual], refl[dual].astype(int)
        same = d[:, 0::2] == d[:, 1::2]
        last_strongest = f[:, 0::2] >= f[:, 1::2]
        r = np.empty(d.shape, np.int16)
        r[:, 0::2] = np.where(same, RT_IDENTICAL, np.where(last_strongest, RT_LAST_STRONGEST, RT_LAST_WEAK))
        r[:, 1::2] = np.where(same, RT_IDENTICAL, np.where(last_strongest, RT_FIRST_WEAK, RT_FIRST_STRONGEST))
        rt[dual] = r
        k = keep[dual]
        k[:, 1::2] &= ~same                       # one point for an identical pair
        keep[dual] = k
    laser = np.broadcast_to(dsr, dist.shape)
    keep &= (dist >= min_range_m) & (dist <= max_range_m)
    dist, refl, azimuth, laser, rt, t = dist[keep], refl[keep], azimuth[keep], laser[keep], rt[keep], t[keep]
    a = np.radians(azimuth / 100.0)
    w = np.radians(VLP16_ELEVATION_DEG)[laser]
    off = VLP16_VERTICAL_OFFSET_M[laser] if vertical_offsets else np.zeros(len(laser))
    xy = dist * np.cos(w) - off * np.sin(w)
    xyz = np.stack([xy * np.cos(a), -xy * np.sin(a), dist * np.sin(w) + off * np.cos(w)], 1)
    return DecodedPoints(xyz, refl.astype(np.uint8), dist, a, w, laser.astype(np.int16),
                         CHANNEL_OF_LASER[laser].astype(np.int16), rt, t)


def read_pcap_packets(path, port: int | None = 2368) -> tuple[np.ndarray, np.ndarray]:
    """Velodyne data packets (P, 1206) and their capture (host) times (P,) s from a classic pcap file
    (Ethernet/IPv4/UDP), all at once; :func:`iter_pcap_packets` reads them in runs."""
    runs = list(iter_pcap_packets(path, port))
    return np.concatenate([r[0] for r in runs]), np.concatenate([r[1] for r in runs])


def iter_pcap_packets(path, port: int | None = 2368, chunk: int = 1024):
    """Runs of up to ``chunk`` data packets ``(packets (P, 1206) uint8, host times (P,) s)`` from a classic pcap
    file (Ethernet, Linux cooked or raw IPv4; UDP to ``port``, None: any). Other packets (position packets on port
    8308, non-UDP frames) are skipped; the file is read as it goes, so a long capture needs no more memory."""
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(24)
        if len(head) < 24:
            raise InputError(f"{path}: too short for a pcap file")
        magic = head[:4]
        if magic in (b"\xd4\xc3\xb2\xa1", b"\x4d\x3c\xb2\xa1"):
            endian, nano = "<", magic == b"\x4d\x3c\xb2\xa1"
        elif magic in (b"\xa1\xb2\xc3\xd4", b"\xa1\xb2\x3c\x4d"):
            endian, nano = ">", magic == b"\xa1\xb2\x3c\x4d"
        else:
            raise InputError(f"{path}: not a pcap file (magic {magic.hex()}); pcapng is not supported")
        linktype = struct.unpack(endian + "I", head[20:24])[0]
        packets, stamps, found = [], [], False
        while True:
            rec = fh.read(16)
            if len(rec) < 16:
                break
            sec, frac, incl, _ = struct.unpack(endian + "IIII", rec)
            frame = fh.read(incl)
            off = 14 if linktype == 1 else 16 if linktype == 113 else 0
            if linktype == 1 and frame[12:14] == b"\x81\x00":
                off += 4
            ip = frame[off:]
            if len(ip) < 28 or ip[0] >> 4 != 4 or ip[9] != 17:
                continue
            ihl = (ip[0] & 0x0F) * 4
            udp = ip[ihl:]
            dport = struct.unpack(">H", udp[2:4])[0]
            payload = udp[8:]
            if len(payload) == PACKET_BYTES and (port is None or dport == port):
                packets.append(np.frombuffer(payload, np.uint8))
                stamps.append(sec + frac * (1e-9 if nano else 1e-6))
                if len(packets) == chunk:
                    found = True
                    yield np.stack(packets), np.asarray(stamps)
                    packets, stamps = [], []
    if packets:
        yield np.stack(packets), np.asarray(stamps)
    elif not found:
        raise InputError(f"{path}: no Velodyne data packets (UDP payloads of {PACKET_BYTES} bytes) found")


def write_pcap(path, packets, stamps_s, port: int = 2368) -> Path:
    """Wrap data packets (P, 1206) into a minimal Ethernet/IPv4/UDP pcap (for tests and exports)."""
    out = [struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1)]
    for pkt, t in zip(np.asarray(packets, np.uint8), np.asarray(stamps_s, float)):
        udp = struct.pack(">HHHH", 2368, port, 8 + PACKET_BYTES, 0) + pkt.tobytes()
        ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, 17, 0, bytes([192, 168, 1, 201]),
                         bytes([255, 255, 255, 255])) + udp
        frame = b"\xff" * 6 + b"\x00" * 6 + b"\x08\x00" + ip
        sec = int(t)
        out.append(struct.pack("<IIII", sec, round((t - sec) * 1e6), len(frame), len(frame)) + frame)
    path = Path(path)
    path.write_bytes(b"".join(out))
    return path
