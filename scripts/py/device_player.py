#!/usr/bin/env python3
"""Plays a sensor CSV file as a real device would send it, with independent protocol
implementations: pymavlink (MAVLink 1/2), pyubx2 (u-blox UBX), pynmeagps (NMEA 0183), and a
fake Linux IIO device (a sysfs tree and a FIFO for its character device).

    device_player.py RUN.csv --dir DIR --imu KIND [--gps KIND] [--rate X] [--garbage]
                     [--drop-at S --drop-for S] [--quantized OUT.csv]

IMU kinds: mavlink-pty, mavlink-udp:PORT (sends to 127.0.0.1:PORT), mavlink-tcp:PORT (listens),
iio. GPS kinds: same (HIL_GPS in the MAVLink stream), raw-int (GPS_RAW_INT in it), ubx-pty,
nmea-pty, none. A pty is reached through a symlink in DIR (as udev's /dev/serial/by-id), so a
device that disappears comes back under the same name.

Prints one JSON line {"ready": {...}} when the devices exist, waits for a line on stdin, plays
the file in real time x RATE, and prints {"sent": {...}} at the end. With --quantized it writes
the CSV of exactly what a receiver decodes (float32 of MAVLink, integer units of UBX, IIO
counts x scale), so that a replay of that file must give the same estimates as the device.
"""
import argparse
import csv
import json
import math
import os
import random
import socket
import struct
import sys
import threading
import time
import tty

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav2  # noqa: E402
from pymavlink.dialects.v10 import common as mav1  # noqa: E402
from pyubx2 import UBXMessage, UBXReader, GET, SET  # noqa: E402,F401
from pynmeagps import NMEAMessage  # noqa: E402

BOOT_US = 7_000_000  # the autopilot has been up 7 s when the file starts
GPS_WEEK_MS = 2_000 * 604_800_000  # an arbitrary week: iTOW = ms of week
TOW0_MS = 345_600_000  # the run starts at this time of week
ACC_SCALE = "0.0005985"
GYR_SCALE = "0.000001"
MAG_SCALE = "0.0015"
IIO_T0_NS = 1_765_000_000_000_000_000


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


class Pty:
    """A pseudo-terminal reached through a symlink; can vanish and come back."""

    def __init__(self, link, on_read=None):
        self.link = link
        self.on_read = on_read
        self.master = None
        self.open()

    def open(self):
        master, slave = os.openpty()
        tty.setraw(slave)
        self.master, self.slave = master, slave
        name = os.ttyname(slave)
        tmp = self.link + ".tmp"
        if os.path.lexists(tmp):
            os.remove(tmp)
        os.symlink(name, tmp)
        os.replace(tmp, self.link)
        if self.on_read:
            threading.Thread(target=self._reader, args=(master,), daemon=True).start()

    def _reader(self, fd):
        while True:
            try:
                b = os.read(fd, 4096)
            except OSError:
                return
            if not b:
                return
            self.on_read(b)

    def close(self):
        if os.path.lexists(self.link):
            os.remove(self.link)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master = None

    def write(self, b):
        if self.master is None:
            return
        view = memoryview(b)
        try:
            while view:
                n = os.write(self.master, view)
                view = view[n:]
        except OSError:
            pass  # the reader went away


class Udp:
    def __init__(self, port):
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to = ("127.0.0.1", port)
        self.up = True

    def write(self, b):
        if self.up:
            try:
                self.s.sendto(b, self.to)
            except OSError:
                pass

    def close(self):
        self.up = False

    def open(self):
        self.up = True


class TcpServer:
    """Listens; the onboard connects. A drop closes the connection and stops listening."""

    def __init__(self, port):
        self.port = port
        self.conn = None
        self.listener = None
        self.open()

    def open(self):
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", self.port))
        self.listener.listen(1)
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        try:
            c, _ = self.listener.accept()
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.conn = c
        except OSError:
            pass

    def write(self, b):
        c = self.conn
        if c is None:
            return
        try:
            c.sendall(b)
        except OSError:
            self.conn = None

    def close(self):
        for s in (self.conn, self.listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self.conn = None


class Iio:
    """A fake IIO device: sysfs attributes in DIR/iio:device0, scans written to a FIFO."""

    def __init__(self, root):
        self.dir = os.path.join(root, "iio:device0")
        self.fifo = os.path.join(root, "iio-fifo")
        scan = os.path.join(self.dir, "scan_elements")
        os.makedirs(scan, exist_ok=True)
        os.makedirs(os.path.join(self.dir, "buffer"), exist_ok=True)
        files = {
            "name": "bmi160",
            "sampling_frequency": "100",
            "buffer/enable": "0",
            "buffer/length": "64",
            "in_accel_scale": ACC_SCALE,
            "in_anglvel_scale": GYR_SCALE,
            "in_magn_x_scale": MAG_SCALE,
            "in_magn_y_scale": MAG_SCALE,
            "in_magn_z_scale": MAG_SCALE,
            "current_timestamp_clock": "realtime",
        }
        # (name, index, type): a mix of the layouts drivers use.
        self.channels = [
            ("in_accel_x", 0, "le:s16/16>>0"),
            ("in_accel_y", 1, "le:s16/16>>0"),
            ("in_accel_z", 2, "le:s16/16>>0"),
            ("in_anglvel_x", 3, "be:s32/32>>0"),
            ("in_anglvel_y", 4, "be:s32/32>>0"),
            ("in_anglvel_z", 5, "be:s32/32>>0"),
            ("in_magn_x", 6, "le:s16/16>>0"),
            ("in_magn_y", 7, "le:s16/16>>0"),
            ("in_magn_z", 8, "le:s16/16>>0"),
            ("in_temp", 9, "le:s16/16>>0"),
            ("in_timestamp", 10, "le:s64/64>>0"),
        ]
        for name, index, ty in self.channels:
            files[f"scan_elements/{name}_en"] = "0"
            files[f"scan_elements/{name}_index"] = str(index)
            files[f"scan_elements/{name}_type"] = ty
        for rel, text in files.items():
            with open(os.path.join(self.dir, rel), "w") as f:
                f.write(text + "\n")
        if os.path.exists(self.fifo):
            os.remove(self.fifo)
        os.mkfifo(self.fifo)
        self.out = None

    def start(self):
        self.out = open(self.fifo, "wb", buffering=0)

    def enabled(self):
        with open(os.path.join(self.dir, "buffer/enable")) as f:
            return f.read().strip() == "1"

    def scan(self, t_ns, acc, gyr, mag):
        """One scan as the enabled elements lay it out (the temperature channel stays off)."""
        sa, sg, sm = float(ACC_SCALE), float(GYR_SCALE), float(MAG_SCALE)
        ra = [max(-32768, min(32767, round(a / sa))) for a in acc]
        rg = [round(g / sg) for g in gyr]
        rm = [max(-32768, min(32767, round(m / 100.0 / sm))) for m in mag]
        b = struct.pack("<3h", *ra) + b"\0\0" + struct.pack(">3i", *rg) + struct.pack("<3h", *rm)
        b += b"\0" * (32 - len(b)) + struct.pack("<q", t_ns)
        decoded = ([r * sa for r in ra], [r * sg for r in rg], [(r * sm) * 100.0 for r in rm])
        return b, decoded

    def write(self, b):
        if self.out is not None:
            try:
                self.out.write(b)
            except OSError:
                self.out = None  # the reader went away (the onboard ended its run)

    def close(self):
        pass

    def open(self):
        pass


def rows_of(path):
    with open(path) as f:
        r = csv.DictReader(f)
        for row in r:
            yield row


def num(row, key):
    v = row.get(key, "")
    return float(v) if v not in ("", "nan") else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("csv")
    ap.add_argument("--dir", required=True)
    ap.add_argument("--imu", required=True)
    ap.add_argument("--gps", default="same")
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--mavlink", type=int, default=2)
    ap.add_argument("--garbage", action="store_true")
    ap.add_argument("--drop-at", type=float)
    ap.add_argument("--drop-for", type=float, default=2.0)
    ap.add_argument("--quantized")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    os.makedirs(a.dir, exist_ok=True)
    rnd = random.Random(a.seed)
    counts = {"imu": 0, "gps": 0, "garbage_bytes": 0, "bad_crc_frames": 0, "truncated_frames": 0,
              "configured": [], "drops": 0}
    ready = {}

    dialect = mav2 if a.mavlink == 2 else mav1
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)

    imu_dev = None
    if a.imu == "mavlink-pty":
        imu_dev = Pty(os.path.join(a.dir, "ttyMAV"))
        ready["mavlink"] = imu_dev.link
    elif a.imu.startswith("mavlink-udp:"):
        imu_dev = Udp(int(a.imu.split(":")[1]))
    elif a.imu.startswith("mavlink-tcp:"):
        imu_dev = TcpServer(int(a.imu.split(":")[1]))
    elif a.imu == "iio":
        imu_dev = Iio(a.dir)
        ready["iio"] = imu_dev.dir
        ready["fifo"] = imu_dev.fifo
    else:
        sys.exit(f"unknown --imu {a.imu}")

    ubx_in = UBXReaderBuffer(counts) if a.gps == "ubx-pty" else None
    gps_dev = None
    if a.gps == "ubx-pty":
        gps_dev = Pty(os.path.join(a.dir, "ttyUBX"), on_read=ubx_in.feed)
        ubx_in.port = gps_dev
        ready["ubx"] = gps_dev.link
    elif a.gps == "nmea-pty":
        gps_dev = Pty(os.path.join(a.dir, "ttyNMEA"))
        ready["nmea"] = gps_dev.link

    print(json.dumps({"ready": ready}), flush=True)
    sys.stdin.readline()
    if isinstance(imu_dev, Iio):
        imu_dev.start()
        t_wait = time.monotonic()
        while not imu_dev.enabled() and time.monotonic() - t_wait < 5:
            time.sleep(0.01)
        counts["iio_buffer_enabled_while_playing"] = imu_dev.enabled()

    qout = None
    if a.quantized:
        qout = open(a.quantized, "w", newline="")
        qw = csv.writer(qout)
        qw.writerow(["t_s", "gyr_x_rad_s", "gyr_y_rad_s", "gyr_z_rad_s", "acc_x_m_s2", "acc_y_m_s2",
                     "acc_z_m_s2", "mag_x_uT", "mag_y_uT", "mag_z_uT", "gps_lat_deg", "gps_lon_deg",
                     "gps_alt_m", "gps_vel_n_m_s", "gps_vel_e_m_s", "gps_vel_d_m_s", "gps_valid",
                     "ref_q_ned_w", "ref_q_ned_x", "ref_q_ned_y", "ref_q_ned_z"])

    def garbage(dev):
        if not a.garbage or rnd.random() > 0.02:
            return
        kind = rnd.randrange(3)
        if kind == 0:
            b = bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 40)))
            # No accidental start bytes: the count of discarded bytes is then exact.
            b = bytes(x for x in b if x not in (0xFD, 0xFE, 0xB5, ord("$")))
            counts["garbage_bytes"] += len(b)
            dev.write(b)
        elif kind == 1:
            m = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
            f = bytearray(m.pack(mav))
            f[-1] ^= 0xFF
            counts["bad_crc_frames"] += 1
            dev.write(bytes(f))
        else:
            m = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
            f = m.pack(mav)
            counts["truncated_frames"] += 1
            dev.write(f[: rnd.randrange(2, len(f) - 1)])

    t_start = time.monotonic()
    dropped_until = None
    # Protocols without a vertical velocity (NMEA, GPS_RAW_INT) carry the altitude of a
    # receiver whose position agrees with its velocity: integrated from the file's vertical
    # velocity (the simulator's position noise is white, a receiver's is not).
    smooth_alt = None
    last_fix_t = None
    for row in rows_of(a.csv):
        t = float(row["t_s"])
        due = t_start + t / a.rate
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        # A device that disappears for a while and comes back.
        if a.drop_at is not None and dropped_until is None and t >= a.drop_at:
            dropped_until = t + a.drop_for
            counts["drops"] += 1
            imu_dev.close()
        if dropped_until is not None and dropped_until > 0:
            if t < dropped_until:
                continue
            imu_dev.open()
            dropped_until = -1.0
        t_us = round(t * 1e6)
        gyr = [float(row[f"gyr_{c}_rad_s"]) for c in "xyz"]
        acc = [float(row[f"acc_{c}_m_s2"]) for c in "xyz"]
        mag = [num(row, f"mag_{c}_uT") for c in "xyz"]
        has_mag = all(m is not None for m in mag)
        valid = row.get("gps_valid", "")
        gps_fix = valid == "1"
        gps_epoch = valid in ("0", "1")
        q_gps = None
        if gps_epoch and a.gps != "none":
            lat, lon, alt = (num(row, k) for k in ("gps_lat_deg", "gps_lon_deg", "gps_alt_m"))
            vel = [num(row, f"gps_vel_{c}_m_s") for c in "ned"]
            counts["gps"] += 1
            if gps_fix and a.gps in ("nmea-pty", "raw-int"):
                if smooth_alt is None:
                    smooth_alt = alt
                else:
                    smooth_alt -= vel[2] * (t - last_fix_t)
                last_fix_t = t
                alt = smooth_alt
            if a.gps == "same":
                lat_i, lon_i = (round(lat * 1e7), round(lon * 1e7)) if gps_fix else (0, 0)
                alt_i = round(alt * 1000) if gps_fix else 0
                v_i = [round(v * 100) for v in vel] if gps_fix else [0, 0, 0]
                m = dialect.MAVLink_hil_gps_message(
                    BOOT_US + t_us, 3 if gps_fix else 1, lat_i, lon_i, alt_i, 90, 120,
                    round(math.hypot(*vel[:2]) * 100) if gps_fix else 0, v_i[0], v_i[1], v_i[2],
                    65535, 12 if gps_fix else 0)
                # Sent just before the IMU sample it belongs to.
                imu_dev.write(m.pack(mav))
                if gps_fix:
                    q_gps = (lat_i * 1e-7, lon_i * 1e-7, alt_i / 1000.0,
                             [v / 100.0 for v in v_i])
            elif a.gps == "raw-int":
                m = dialect.MAVLink_gps_raw_int_message(
                    BOOT_US + t_us, 3 if gps_fix else 1,
                    round(lat * 1e7) if gps_fix else 0, round(lon * 1e7) if gps_fix else 0,
                    round(alt * 1000) if gps_fix else 0, 90, 120,
                    round(math.hypot(*vel[:2]) * 100) if gps_fix else 65535,
                    round(math.degrees(math.atan2(vel[1], vel[0])) % 360 * 100) if gps_fix else 65535,
                    12)
                imu_dev.write(m.pack(mav))
            elif a.gps == "ubx-pty":
                # The epoch the fix describes is 50 ms before it is sent (the simulator's latency).
                itow = TOW0_MS + round(t * 1000) - 50
                # UTC: 2026-12-15T01:02:03Z at iTOW = TOW0_MS.
                utc_ms = 3723_000 + itow - TOW0_MS
                hh, rem = divmod(utc_ms // 1000, 3600)
                mi, se = divmod(rem, 60)
                if gps_fix:
                    m = UBXMessage("NAV", "NAV-PVT", GET, iTOW=itow, year=2026, month=12, day=15,
                                   hour=hh, min=mi, second=se, nano=(utc_ms % 1000) * 1_000_000,
                                   validDate=1, validTime=1, fullyResolved=1, fixType=3,
                                   gnssFixOk=1, numSV=14, lon=lon, lat=lat,
                                   height=round(alt * 1000), hMSL=round(alt * 1000) - 10_000,
                                   hAcc=1500, vAcc=2500, velN=round(vel[0] * 1000),
                                   velE=round(vel[1] * 1000), velD=round(vel[2] * 1000),
                                   gSpeed=round(math.hypot(*vel[:2]) * 1000), headMot=0,
                                   sAcc=80, headAcc=0, pDOP=1.2)
                else:
                    m = UBXMessage("NAV", "NAV-PVT", GET, iTOW=itow, fixType=0, gnssFixOk=0,
                                   numSV=0)
                # u-blox also talks NMEA on the same port.
                gps_dev.write(m.serialize() + b"$GNTXT,01,01,02,u-blox spinatt test*00\r\n")
            elif a.gps == "nmea-pty":
                tod = 3723.0 + t - 0.05  # 01:02:03 plus run time, 50 ms latency
                hh, rem = divmod(tod, 3600)
                mm, ss = divmod(rem, 60)
                time_text = f"{int(hh):02d}:{int(mm):02d}:{ss:05.2f}"
                if gps_fix:
                    gga = NMEAMessage("GN", "GGA", GET, time=time_text, lat=lat, NS="N" if lat >= 0 else "S",
                                      lon=lon, EW="E" if lon >= 0 else "W", quality=1, numSV=12,
                                      HDOP=0.8, alt=round(alt - 10.0, 2), altUnit="M", sep=10.0,
                                      sepUnit="M")
                    spd_kn = math.hypot(*vel[:2]) / (1852.0 / 3600.0)
                    cog = math.degrees(math.atan2(vel[1], vel[0])) % 360
                    rmc = NMEAMessage("GN", "RMC", GET, time=time_text, status="A", lat=lat,
                                      NS="N" if lat >= 0 else "S", lon=lon,
                                      EW="E" if lon >= 0 else "W", spd=round(spd_kn, 3),
                                      cog=round(cog, 2), date="2026-12-15", posMode="A")
                else:
                    gga = NMEAMessage("GN", "GGA", GET, time=time_text, quality=0, numSV=0)
                    rmc = NMEAMessage("GN", "RMC", GET, time=time_text, status="V",
                                      date="2026-12-15", posMode="N")
                gps_dev.write(gga.serialize() + rmc.serialize())
        # The IMU sample.
        if isinstance(imu_dev, Iio):
            b, (qa, qg, qm) = imu_dev.scan(IIO_T0_NS + round(t * 1e9), acc, gyr,
                                          mag if has_mag else [0.0, 0.0, 0.0])
            imu_dev.write(b)
            q_acc, q_gyr, q_mag = qa, qg, qm
        else:
            fields = 0x3F | (0x1C0 if has_mag else 0)
            mg = [m / 100.0 for m in mag] if has_mag else [0.0, 0.0, 0.0]
            m = dialect.MAVLink_highres_imu_message(
                BOOT_US + t_us, acc[0], acc[1], acc[2], gyr[0], gyr[1], gyr[2], mg[0], mg[1],
                mg[2], 1013.0, 0.0, 120.0, 25.0, fields, 0) if a.mavlink == 2 else \
                dialect.MAVLink_highres_imu_message(
                BOOT_US + t_us, acc[0], acc[1], acc[2], gyr[0], gyr[1], gyr[2], mg[0], mg[1],
                mg[2], 1013.0, 0.0, 120.0, 25.0, fields)
            imu_dev.write(m.pack(mav))
            q_acc, q_gyr = [f32(x) for x in acc], [f32(x) for x in gyr]
            q_mag = [f32(x) * 100.0 for x in mg]
        counts["imu"] += 1
        garbage(imu_dev)
        if qout:
            g = q_gps
            cells = [f"{t:.6f}"] + [repr(x) for x in q_gyr] + [repr(x) for x in q_acc]
            cells += [repr(x) for x in q_mag] if has_mag else ["", "", ""]
            if g is not None:
                cells += [repr(g[0]), repr(g[1]), repr(g[2])] + [repr(v) for v in g[3]] + ["1"]
            elif gps_epoch and a.gps == "same":
                cells += ["", "", "", "", "", "", "0"]
            else:
                cells += ["", "", "", "", "", "", ""]
            cells += [row.get(k, "") for k in ("ref_q_ned_w", "ref_q_ned_x", "ref_q_ned_y", "ref_q_ned_z")]
            qw.writerow(cells)
    if qout:
        qout.close()
    time.sleep(0.5)
    print(json.dumps({"sent": counts}), flush=True)


class UBXReaderBuffer:
    """Reads what the onboard sends to the receiver (pyubx2), answers CFG-VALSET with ACK-ACK."""

    def __init__(self, counts):
        self.counts = counts
        self.buf = b""
        self.port = None

    def feed(self, b):
        self.buf += b
        while True:
            i = self.buf.find(b"\xb5\x62")
            if i < 0 or len(self.buf) < i + 8:
                return
            n = struct.unpack("<H", self.buf[i + 4:i + 6])[0]
            if len(self.buf) < i + 8 + n:
                return
            frame, self.buf = self.buf[i:i + 8 + n], self.buf[i + 8 + n:]
            try:
                msg = UBXReader.parse(frame, msgmode=SET)
            except Exception as e:  # an invalid frame: say so in the summary
                self.counts["configured"].append(f"unparsable: {e}")
                continue
            if msg.identity == "CFG-VALSET":
                self.counts["configured"] = sorted(
                    k for k in msg.__dict__ if k.startswith("CFG_"))
                self.counts["configured_values"] = {
                    k: getattr(msg, k) for k in msg.__dict__ if k.startswith("CFG_")}
                ack = UBXMessage("ACK", "ACK-ACK", GET, clsID=0x06, msgID=0x8A)
                self.port.write(ack.serialize())


if __name__ == "__main__":
    main()
