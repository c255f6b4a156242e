"""``sinsd sim``: the simulated bridge (or autopilot). A study scenario's truth through the
ADIS16354 error model, quantised and saturating, as bridge frames at the sensor rate with
SYNC/TEMP/STATUS — on slcan over a pty it creates and prints (``--pty``), on any python-can
bus (``--interface``/``--channel``), or as MAVLink to a URL (``--mavlink``); ``--out FILE``
writes a log instead (.tlog: MAVLink; .asc/.blf/.log/.trc/.csv: CAN).

With ``--pty`` the first line printed is the pty's path; streaming starts when a reader
opens the slcan channel (``O``), so nothing is lost before it listens, and the second line,
``streaming <t0>``, gives the host's monotonic time (s) of sim time 0.
"""

from __future__ import annotations

import argparse


def _register(v: str) -> int:
    """An 8-bit register value, decimal or 0x-hex."""
    try:
        n = int(v, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {v!r}") from None
    if not 0 <= n <= 0xFF:
        raise argparse.ArgumentTypeError(f"must be 0..255 (0x00..0xFF), got {v}")
    return n


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sinsd.sim.truth import SCENARIO_NAMES

    parser.add_argument("--scenario", default="circle", choices=SCENARIO_NAMES)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=60.0, metavar="S",
                        help="sim seconds to send (inf: until interrupted)")
    parser.add_argument("--sensor", default="table1", choices=("table1", "table2"))
    parser.add_argument("--speed", default=None, metavar="1|max",
                        help="real-time factor or 'max' (default: 1 on a link, max to --out)")
    out = parser.add_mutually_exclusive_group(required=True)
    out.add_argument("--pty", action="store_true", help="slcan on a new pty; prints its path")
    out.add_argument("--interface", help="python-can interface for the frames (e.g. socketcan)")
    out.add_argument("--mavlink", metavar="URL", help="pymavlink URL, e.g. udpout:127.0.0.1:14550")
    out.add_argument("--out", metavar="FILE", help="write a log instead of a link")
    parser.add_argument("--channel", help="python-can channel (with --interface)")
    parser.add_argument("--faults", default="", metavar="SPEC",
                        help="bridge faults, e.g. crc=0.01,dlc=0.001,stale=0.001,dropout=20:25")
    parser.add_argument("--ctr0", type=int, default=0, help="bridge counter at sample 0")
    parser.add_argument("--time0-us", type=int, default=0, help="bridge µs clock at sample 0")
    parser.add_argument("--smpl-prd", type=_register, default=0x01, metavar="REG",
                        help="the ADIS16354's SMPL_PRD (0x01: 819.2 SPS; 0x07: 204.8 SPS)")
    parser.add_argument("--imu-message", default="SCALED_IMU",
                        choices=("SCALED_IMU", "HIGHRES_IMU"), help="MAVLink IMU message")
    parser.add_argument("--imu-rate", type=float, default=100.0, metavar="HZ")
    parser.add_argument("--gnss-rate", type=float, default=5.0, metavar="HZ")
    parser.add_argument("--signing-key", metavar="KEYFILE",
                        help="sign MAVLink 2 output with this key (32 bytes or 64 hex)")
    parser.add_argument("--open-timeout", type=float, default=30.0, metavar="S",
                        help="with --pty: give up if no reader opens the channel in time")


SLICE_S = 0.25  # sim seconds produced per step when not paced


def write_log(path: str, gen, *, duration_s: float, signing_key: bytes | None = None) -> None:
    """What ``sinsd sim --out PATH`` writes: ``gen``'s output over [0, ``duration_s``) s as a
    log, a ``SimMavlink`` to a .tlog (signed with ``signing_key`` if given), a ``SimBridge``
    to a python-can log (format by suffix). Generation is linear in the duration."""
    from sinsd.sim.bridge import SimMavlink

    if isinstance(gen, SimMavlink):
        sink, finish = _tlog_sink(path, signing_key)

        def produce(t_end: float) -> None:
            for t, m in gen.messages_until(t_end):
                sink(t, m)
    else:
        sink, finish = _can_log_sink(path)

        def produce(t_end: float) -> None:
            sink(gen.frames_until(t_end))
    try:
        t_sim = 0.0
        while t_sim < duration_s:
            t_next = min(duration_s, t_sim + SLICE_S)
            produce(t_next)
            t_sim = t_next
    finally:
        finish()


def _slcan(cid: int, data: bytes) -> bytes:
    return b"t%03X%d%s\r" % (cid, len(data), data.hex().upper().encode())


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    from sinsd.sensors import SENSOR_TABLES
    from sinsd.sim.bridge import FaultPlan, SimBridge, SimMavlink

    sensor = SENSOR_TABLES[args.sensor]
    to_file = args.out is not None
    speed = None if (args.speed == "max" or (args.speed is None and to_file)) else \
        float(args.speed or 1.0)
    mav_mode = args.mavlink is not None or (to_file and args.out.lower().endswith(".tlog"))
    key = None
    if args.signing_key:
        from drivers.mavlink import read_key_file

        key = read_key_file(args.signing_key)

    if mav_mode:
        gen = SimMavlink(scenario=args.scenario, seed=args.seed, sensor=sensor,
                         imu_message=args.imu_message, imu_rate_hz=args.imu_rate,
                         gnss_rate_hz=args.gnss_rate)
        if to_file and speed is None:
            write_log(args.out, gen, duration_s=args.duration, signing_key=key)
            return 0
        sink, finish = _mavlink_sink(args, key)

        def produce(t_end: float) -> None:
            for t, m in gen.messages_until(t_end):
                sink(t, m)
    else:
        try:
            faults = FaultPlan.parse(args.faults)
        except ValueError as e:
            print(f"sinsd sim: --faults: {e}", file=sys.stderr)
            return 2
        gen = SimBridge(scenario=args.scenario, seed=args.seed, sensor=sensor, faults=faults,
                        ctr0=args.ctr0, time0_us=args.time0_us, smpl_prd=args.smpl_prd)
        if to_file and speed is None:
            write_log(args.out, gen, duration_s=args.duration)
            return 0
        sink, finish = _can_sink(args)
        if sink is None:
            return 1

        def produce(t_end: float) -> None:
            sink(gen.frames_until(t_end))

    t_sim = 0.0
    t0 = time.monotonic()
    if getattr(args, "pty", False):
        # the host's monotonic time of sim time 0: another process can stream in step
        print(f"streaming {t0:.6f}", flush=True)
    try:
        while t_sim < args.duration:
            if speed is None:
                t_next = min(args.duration, t_sim + SLICE_S)
            else:
                t_next = min(args.duration, (time.monotonic() - t0) * speed)
                if t_next - t_sim < 0.005 and t_next < args.duration:
                    time.sleep(0.005)
                    continue
            produce(t_next)
            t_sim = t_next
    except (BrokenPipeError, OSError) as e:
        print(f"sinsd sim: link closed: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    finally:
        finish()
    return 0


def _can_sink(args):
    """(sink(frames), finish()) for the CAN outputs."""
    import os
    import sys

    if args.pty:
        import select
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)
        print(os.ttyname(slave), flush=True)
        # wait for the reader's slcan "O" (open channel); answer nothing, as a CANable does
        got = b""
        deadline = args.open_timeout
        while b"O\r" not in got:
            r, _, _ = select.select([master], [], [], deadline)
            if not r:
                print("sinsd sim: no slcan reader opened the channel", file=sys.stderr)
                return None, None
            got += os.read(master, 1024)

        def sink(frames) -> None:
            if frames:
                buf = b"".join(_slcan(c, d) for _, c, d in frames)
                view = memoryview(buf)
                while view:
                    n = os.write(master, view)
                    view = view[n:]
            r, _, _ = select.select([master], [], [], 0)
            if r:
                os.read(master, 4096)  # drain the reader's commands

        def finish() -> None:
            import time

            time.sleep(0.3)  # let the reader drain the pty before the hang-up discards it
            os.close(master)
            os.close(slave)

        return sink, finish

    import can

    if args.out:
        return _can_log_sink(args.out)

    bus = can.Bus(interface=args.interface, channel=args.channel)

    def sink(frames) -> None:
        for t, c, d in frames:
            bus.send(can.Message(timestamp=t, arbitration_id=c, data=d, is_extended_id=False,
                                 dlc=len(d)))

    return sink, bus.shutdown


def _can_log_sink(path: str):
    """(sink(frames), finish()) writing a python-can log; timestamps are sim times."""
    import can

    logger = can.Logger(path)

    def sink(frames) -> None:
        for t, c, d in frames:
            logger(can.Message(timestamp=t, arbitration_id=c, data=d, is_extended_id=False,
                               dlc=len(d)))

    return sink, logger.stop


def _tlog_sink(path: str, key: bytes | None):
    """(sink(t, message), finish()) writing a .tlog as system 1, component 1; record times
    are 1e9 s + sim time."""
    from drivers.mavlink import mavlink
    from drivers.tlog import TlogWriter

    mav = mavlink.MAVLink(None, 1, 1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    w = TlogWriter(path)

    def sink(t, m) -> None:
        w.write(m.pack(mav), t_s=1.0e9 + t)
        mav.seq = (mav.seq + 1) % 256

    return sink, w.close


def _mavlink_sink(args, key):
    from drivers.mavlink import mavutil

    if args.out:
        return _tlog_sink(args.out, key)

    conn = mavutil.mavlink_connection(args.mavlink, source_system=1, source_component=1)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)

    def sink(t, m) -> None:
        conn.mav.send(m)

    return sink, conn.close


def main(argv: list[str] | None = None) -> int:
    """``python -m sinsd.cli.sim``: the subcommand alone."""
    from sinsd.cli import subcommand_main

    return subcommand_main("sim", argv)


if __name__ == "__main__":
    raise SystemExit(main())
