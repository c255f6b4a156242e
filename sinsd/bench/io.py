"""Throughput figures for the drivers (``sinsd bench`` prints them). Medians and spreads over
repeats, never single timings (2 shared cores); nothing here asserts a time."""

from __future__ import annotations

import statistics
import time


def _stats(rates: list[float]) -> dict:
    med = statistics.median(rates)
    return {"median": med, "min": min(rates), "max": max(rates),
            "spread_pct": 100.0 * (max(rates) - min(rates)) / med if med else 0.0}


def bench_bridge_decode(n_frames: int = 200_000, *, repeats: int = 5,
                        with_cantools: bool = True) -> dict:
    """Bridge decode rate on one core, frames/s, from python-can ``Message``s (the live path)
    and from raw (id, bytes) pairs; optionally cantools on the DBC for comparison."""
    import can

    from drivers.bridge import BridgeDecoder
    from sinsd.sim.bridge import SimBridge

    sb = SimBridge(scenario="circle", seed=0)
    frames = []
    t = 0.0
    while len(frames) < n_frames:
        t += 1.0
        frames += sb.frames_until(t)
    frames = frames[:n_frames]
    msgs = [can.Message(timestamp=ft, arbitration_id=c, data=d, is_extended_id=False)
            for ft, c, d in frames]
    pairs = [(c, d) for _, c, d in frames]
    msg_rates, raw_rates = [], []
    samples = 0
    for _ in range(repeats):
        dec = BridgeDecoder()
        t0 = time.perf_counter()
        samples = len(dec.feed_messages(msgs))
        msg_rates.append(n_frames / (time.perf_counter() - t0))
        dec = BridgeDecoder()
        feed = dec.feed
        t0 = time.perf_counter()
        for c, d in pairs:
            feed(c, d)
        raw_rates.append(n_frames / (time.perf_counter() - t0))
    out = {"frames": n_frames, "samples": samples, "repeats": repeats,
           "frames_per_s": _stats(msg_rates), "raw_frames_per_s": _stats(raw_rates),
           "target_frames_per_s": 100_000, "realtime_frames_per_s": 2 * 819.2 + 30}
    if with_cantools:
        from drivers.dbc import load_dbc

        db = load_dbc()
        k = min(20_000, n_frames)
        rates = []
        for _ in range(max(1, repeats // 2)):
            t0 = time.perf_counter()
            for c, d in pairs[:k]:
                db.decode_message(c, d)
            rates.append(k / (time.perf_counter() - t0))
        out["cantools_frames_per_s"] = _stats(rates)
        out["speedup_vs_cantools"] = out["frames_per_s"]["median"] / out[
            "cantools_frames_per_s"]["median"]
    return out


def bench_mavlink_parse(n_msgs: int = 50_000, *, repeats: int = 5) -> dict:
    """MAVLink 2 parse + convert rate, messages/s, one SCALED_IMU per feed (as UDP delivers
    them), unsigned and signed (SHA-256 check per message)."""
    from drivers.mavlink import MavlinkDecoder, mavlink

    key = bytes(range(32))
    results = {}
    for signed in (False, True):
        mav = mavlink.MAVLink(None, 1, 1)
        if signed:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = 1
        packets = []
        for i in range(n_msgs):
            m = mavlink.MAVLink_scaled_imu_message(i, 1, 2, -1000, 3, 4, 5, 0, 0, 0, 3000)
            packets.append(bytes(m.pack(mav)))
            mav.seq = (mav.seq + 1) % 256
        rates = []
        for _ in range(repeats):
            dec = MavlinkDecoder(signing_key=key if signed else None)
            t0 = time.perf_counter()
            for p in packets:
                dec.feed(p)
            rates.append(n_msgs / (time.perf_counter() - t0))
            if dec.counters["samples"] != n_msgs:
                raise RuntimeError(f"MAVLink bench decoded wrongly: {dec.counters}")
        results["signed" if signed else "unsigned"] = _stats(rates)
    return {"messages": n_msgs, "repeats": repeats, "messages_per_s": results}


if __name__ == "__main__":
    import json

    print(json.dumps({"bridge_decode": bench_bridge_decode(),
                      "mavlink_parse": bench_mavlink_parse()}, indent=2))
