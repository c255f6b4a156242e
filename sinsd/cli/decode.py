"""``sinsd decode FILE [--json]``: decode a bridge CAN log, a MAVLink .tlog, a PX4 ULog or an
ArduPilot DataFlash log and print one line per accepted IMU sample, one per GNSS fix, and a
final summary (a bridge engineer's debugging tool). Uses exactly the decoders the daemon runs;
autopilot logs are read by ``drivers.ulog``/``drivers.dataflash`` (see ``docs/logs.md``)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE",
                        help="python-can log (.asc .blf .log .trc .csv), MAVLink .tlog, "
                             "PX4 ULog (.ulg) or ArduPilot DataFlash (.bin)")
    parser.add_argument("--json", action="store_true", help="JSON lines")
    parser.add_argument("--signing-key", metavar="KEYFILE",
                        help="MAVLink 2 signing key file (unsigned packets are then rejected)")
    parser.add_argument("--imu-message", metavar="NAME",
                        help="MAVLink IMU message to use (default: the first one seen)")
    parser.add_argument("--summary-only", action="store_true",
                        help="print only the summary")


def run(args: argparse.Namespace) -> int:
    import sys

    from drivers.replay import ReplaySource, log_kind

    try:
        from drivers.logformat import AUTOPILOT_FORMATS, AutopilotLogSource, log_format

        if log_format(args.file) in AUTOPILOT_FORMATS:
            src = AutopilotLogSource(path=args.file)
        else:
            decoder = None
            if log_kind(args.file) == "tlog":
                from drivers.mavlink import MavlinkDecoder, read_key_file

                key = read_key_file(args.signing_key) if args.signing_key else None
                decoder = MavlinkDecoder(signing_key=key, imu_message=args.imu_message)
            src = ReplaySource(path=args.file, speed=None, decoder=decoder)
        src.open()
    except (OSError, ValueError) as e:
        print(f"sinsd decode: {e}", file=sys.stderr)
        return 2
    try:
        _print(args, src)
    except BrokenPipeError:  # e.g. piped into head: not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _print(args: argparse.Namespace, src) -> None:
    import json
    import sys

    from drivers.samples import GnssFix, ImuSample

    write = sys.stdout.write
    while not src.eof:
        lines = []
        for item in src.poll(0.0):
            if args.summary_only:
                continue
            if isinstance(item, ImuSample):
                if args.json:
                    lines.append(json.dumps(item.to_json()))
                else:
                    a, g = item.accel_mps2, item.gyro_radps
                    lines.append(
                        f"{item.t_s:12.6f} #{item.sample_index:<10d} {item.source:<11s} "
                        f"acc {a[0]:+9.4f} {a[1]:+9.4f} {a[2]:+9.4f} m/s2  "
                        f"gyro {g[0]:+9.5f} {g[1]:+9.5f} {g[2]:+9.5f} rad/s  "
                        f"T {item.temperature_c:5.1f}C {','.join(sorted(item.flags))}")
            elif isinstance(item, GnssFix):
                if args.json:
                    lines.append(json.dumps(item.to_json()))
                else:
                    v = item.velocity_ned_mps
                    lines.append(
                        f"{item.t_s:12.6f} GNSS fix {item.fix_type} {item.lat_deg:.7f} "
                        f"{item.lon_deg:.7f} {item.alt_m:.2f} m  vel {v[0]:+.2f} {v[1]:+.2f} "
                        f"{v[2]:+.2f} m/s  acc h {item.h_acc_m:.2f} v {item.v_acc_m:.2f} m")
        if lines:
            write("\n".join(lines) + "\n")
    src.close()
    summary = src.counters.summary()
    if args.json:
        write(json.dumps({"summary": summary}) + "\n")
    else:
        write(f"received {summary['received']}  accepted {summary['accepted']}  "
              f"missing_samples {summary['missing_samples']}\n")
        write("rejected " + (" ".join(f"{k}={v}" for k, v in sorted(summary["rejected"].items()))
                             or "none") + "\n")
        write("flagged " + (" ".join(f"{k}={v}" for k, v in sorted(summary["flagged"].items()))
                            or "none") + "\n")


def main(argv: list[str] | None = None) -> int:
    """``python -m sinsd.cli.decode``: the subcommand alone."""
    from sinsd.cli import subcommand_main

    return subcommand_main("decode", argv)


if __name__ == "__main__":
    raise SystemExit(main())
