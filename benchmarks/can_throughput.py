"""CAN throughput: decode + integrity-check rate for the reference car's full message set, and the
control tick over CAN.

    python benchmarks/can_throughput.py [--seconds 20] [--ticks 1500] [--repeat 3] [--realtime-seconds 10]

1. Frames: the simulated car's ECUs (sim/can_ecus.py) drive an expert episode for --seconds and the
   frames they send are captured (all eleven sensor messages at their DBC periods, ~480 frames/s, plus
   parkpilot's four command messages at 50 Hz). They are then pushed through a fresh `CanDecoder`
   (checksum, counter, range, timeout checks, then conversion to measurements, a flush every 20 ms)
   --repeat times; the best rate counts. A real bus carries 2,000-4,000 frames/s.
2. Tick: the expert drives --ticks control ticks through `DriveLoop` (EKF, expert, supervisor) on
   SimVehicle and on SimCanVehicle with the same seed. Reported: the CanVehicle's own part of a tick
   (read: drain + decode + checks; write: encode + send of the four commands) and the whole tick on both.
3. Real time: the same stack on the wall clock for --realtime-seconds (SimCanVehicle realtime=True: the
   ECUs in a thread, frames stamped on arrival, CanVehicle pacing its reads): ticks/s, period jitter,
   how late frames went out, faults (the first tick includes the expert's route planning).

Prints the figures; the last line is JSON (benchmarks/_common.py emit -> results/can_throughput.json).
"""
from __future__ import annotations

import argparse
import time

from _common import emit


def _pct(xs, q):
    xs = sorted(xs)
    return xs[min(int(q * len(xs)), len(xs) - 1)] if xs else float("nan")


def capture_frames(seconds: float, seed: int):
    from parkpilot.drivers.expert import ExpertConfig, ExpertDriver
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.estimation import Ekf
    from parkpilot.loop import DriveLoop
    from parkpilot.scene import DEFAULT_SCENE, load_scene
    from parkpilot.sim.vehicle import SimVehicleConfig
    from parkpilot.sim_can import SimCanVehicle
    from parkpilot.types import VehicleParams
    scene, p = load_scene(DEFAULT_SCENE), VehicleParams()
    ep = sample_episode(scene, seed, EpisodeConfig(distance_class="long"), p)
    v = SimCanVehicle(scene, ep, p, SimVehicleConfig(render_cameras=False), autonomy="engaged")
    loop = DriveLoop(v, Ekf(p), ExpertDriver.for_episode(scene, ep, p, ExpertConfig()), goal=ep.target,
                     auto_engage=True)
    frames = []
    while v.t < seconds:
        loop.step()
        frames += [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_error_frame) for m in v.raw_frames]
    v.close()
    return frames


def decode_rate(frames, repeat: int, period: float = 0.02) -> dict:
    from parkpilot.vehicle.can import CanDecoder
    from parkpilot.vehicle.codec import default_codec
    codec = default_codec()
    best, samples, faults = 0.0, 0, None
    for _ in range(repeat):
        dec = CanDecoder(codec, time_origin=0.0)
        next_cut = period
        n = 0
        t0 = time.perf_counter()
        for ts, fid, data, err in frames:
            while ts > next_cut:
                b = dec.flush(next_cut)
                n += len(b.imu) + len(b.wheel_speed) + len(b.steering) + len(b.pedals) + len(b.gnss) + len(b.ultrasonic)
                next_cut += period
            dec.feed(ts, fid, data, is_error_frame=err)
        dt = time.perf_counter() - t0
        best = max(best, len(frames) / dt)
        samples, faults = n, dec.faults
    # The same frames through the integrity checks alone (no conversion) and cantools' decode alone.
    from parkpilot.vehicle.integrity import IntegrityMonitor
    mon = IntegrityMonitor(codec)
    t0 = time.perf_counter()
    for ts, fid, data, err in frames:
        mon.feed(ts, fid, data, is_error_frame=err)
    checks = len(frames) / (time.perf_counter() - t0)
    rx = [(fid, data) for _, fid, data, _ in frames if fid in codec.specs]
    t0 = time.perf_counter()
    for fid, data in rx:
        codec.decode(fid, data)
    raw = len(rx) / (time.perf_counter() - t0)
    return {"frames": len(frames), "decode_integrity_fps": round(best), "integrity_only_fps": round(checks),
            "cantools_decode_fps": round(raw), "samples": samples, "faults_seen": list(faults or ())}


def tick_times(ticks: int, seed: int) -> dict:
    from parkpilot.drivers.expert import ExpertConfig, ExpertDriver
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.estimation import Ekf
    from parkpilot.loop import DriveLoop
    from parkpilot.scene import DEFAULT_SCENE, load_scene
    from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
    from parkpilot.sim_can import SimCanVehicle
    from parkpilot.types import VehicleParams
    scene, p = load_scene(DEFAULT_SCENE), VehicleParams()
    out = {}
    for kind in ("sim", "sim-can"):
        ep = sample_episode(scene, seed, EpisodeConfig(distance_class="long"), p)
        cfg = SimVehicleConfig(render_cameras=False)
        v = SimCanVehicle(scene, ep, p, cfg, autonomy="engaged") if kind == "sim-can" else SimVehicle(scene, ep, p, cfg)
        can_ms = []
        if kind == "sim-can":                  # time CanVehicle's own read and write inside the tick
            inner = v.can
            r0, w0 = inner.read, inner.write

            def read():
                t = time.perf_counter()
                b = r0()
                can_ms.append(["r", (time.perf_counter() - t) * 1e3])
                return b

            def write(cmd):
                t = time.perf_counter()
                w0(cmd)
                can_ms.append(["w", (time.perf_counter() - t) * 1e3])
            inner.read, inner.write = read, write
        loop = DriveLoop(v, Ekf(p), ExpertDriver.for_episode(scene, ep, p, ExpertConfig()), goal=ep.target,
                         auto_engage=True)
        total = []
        for _ in range(ticks):
            t = time.perf_counter()
            loop.step()
            total.append((time.perf_counter() - t) * 1e3)
        out[kind] = {"tick_ms_p50": round(_pct(total, 0.5), 3), "tick_ms_p95": round(_pct(total, 0.95), 3),
                     "tick_ms_max": round(max(total), 3)}
        if kind == "sim-can":
            rd = [x for k, x in can_ms if k == "r"]
            wr = [x for k, x in can_ms if k == "w"]
            out[kind].update({"can_read_ms_p50": round(_pct(rd, 0.5), 3), "can_read_ms_p95": round(_pct(rd, 0.95), 3),
                              "can_write_ms_p50": round(_pct(wr, 0.5), 3), "can_write_ms_p95": round(_pct(wr, 0.95), 3),
                              "frames_per_tick": round(v.can.frames_rx / ticks, 1)})
            v.close()
    return out


def realtime(seconds: float, seed: int) -> dict:
    """The real-car code path on the wall clock (SimCanVehicle realtime: ECUs in a thread, frames stamped
    on arrival, CanVehicle pacing its reads): ticks achieved, tick period jitter, faults."""
    from parkpilot.drivers.expert import ExpertConfig, ExpertDriver
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.estimation import Ekf
    from parkpilot.loop import DriveLoop
    from parkpilot.scene import DEFAULT_SCENE, load_scene
    from parkpilot.sim.vehicle import SimVehicleConfig
    from parkpilot.sim_can import SimCanVehicle
    from parkpilot.types import VehicleParams
    scene, p = load_scene(DEFAULT_SCENE), VehicleParams()
    ep = sample_episode(scene, seed, EpisodeConfig(distance_class="long"), p)
    v = SimCanVehicle(scene, ep, p, SimVehicleConfig(render_cameras=False), realtime=True)
    loop = DriveLoop(v, Ekf(p), ExpertDriver.for_episode(scene, ep, p, ExpertConfig()), goal=ep.target,
                     auto_engage=True)
    stamps = []
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        loop.step()
        stamps.append(time.perf_counter())
    v.close()
    gaps = [(b - a) * 1e3 for a, b in zip(stamps, stamps[1:])]
    return {"seconds": seconds, "ticks_per_s": round(len(stamps) / seconds, 1),
            "period_ms_p50": round(_pct(gaps, 0.5), 2), "period_ms_p99": round(_pct(gaps, 0.99), 2),
            "period_ms_max": round(max(gaps), 1), "frame_late_ms_max": round(v._thread.late_s * 1e3, 1),
            "faults": [e.fault for e in v.fault_events]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds of traffic to capture")
    ap.add_argument("--ticks", type=int, default=1500, help="control ticks per vehicle for the tick timing")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--realtime-seconds", type=float, default=10.0, help="wall seconds of the real-time run")
    args = ap.parse_args()
    t0 = time.perf_counter()
    frames = capture_frames(args.seconds, args.seed)
    rx = sum(1 for f in frames if f[1] < 0x200)
    print(f"captured {len(frames)} frames in {args.seconds:.0f} s simulated ({rx / args.seconds:.0f} rx frames/s, "
          f"{(len(frames) - rx) / args.seconds:.0f} tx frames/s)")
    d = decode_rate(frames, args.repeat)
    print(f"decode + integrity: {d['decode_integrity_fps']:,} frames/s (integrity checks alone "
          f"{d['integrity_only_fps']:,}, cantools decode alone {d['cantools_decode_fps']:,}); "
          f"a real bus carries 2,000-4,000 frames/s")
    tk = tick_times(args.ticks, args.seed)
    for kind, f in tk.items():
        print(f"{kind:8s} tick p50 {f['tick_ms_p50']:.2f} ms, p95 {f['tick_ms_p95']:.2f} ms, max {f['tick_ms_max']:.1f} ms"
              + (f"; CanVehicle read p50 {f['can_read_ms_p50']:.3f} / p95 {f['can_read_ms_p95']:.3f} ms, write p50 "
                 f"{f['can_write_ms_p50']:.3f} / p95 {f['can_write_ms_p95']:.3f} ms, {f['frames_per_tick']} frames per tick"
                 if kind == "sim-can" else ""))
    rt = realtime(args.realtime_seconds, args.seed)
    print(f"real time: {rt['ticks_per_s']} ticks/s, period p50 {rt['period_ms_p50']} ms, p99 {rt['period_ms_p99']} ms, "
          f"max {rt['period_ms_max']} ms; frames at most {rt['frame_late_ms_max']} ms late; faults {rt['faults'] or 'none'}")
    figures = {"frames": d["frames"], "rx_frames_per_s_sim": round(rx / args.seconds, 1),
               "decode_integrity_fps": d["decode_integrity_fps"], "integrity_only_fps": d["integrity_only_fps"],
               "cantools_decode_fps": d["cantools_decode_fps"], "faults_seen": d["faults_seen"],
               "tick": tk, "realtime": rt, "seconds": args.seconds, "ticks": args.ticks, "wall_s": round(time.perf_counter() - t0, 1)}
    emit("can_throughput", figures)


if __name__ == "__main__":
    main()
