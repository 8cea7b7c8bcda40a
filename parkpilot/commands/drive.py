"""`parkpilot drive`: drive the simulated car with the keyboard and record each episode (docs/driving.md)."""
from __future__ import annotations

import argparse
import json
import math

from parkpilot.scene import DEFAULT_SCENE


def register(sub) -> None:
    p = sub.add_parser("drive", help="drive the simulated car with the keyboard, recording demonstrations",
                       description="Open a window with the top-down view, the four cameras and a HUD. "
                                   "Each episode is recorded from its start; Enter/N saves it and starts "
                                   "the next, R discards it, Esc/Q saves and quits, H shows the keys.")
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene file (default: scenes/default.toml)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the first episode (episode k uses seed+k); default: random")
    p.add_argument("--range", choices=("short", "long"), default="short",
                   help="start distance class: short (<= 20 m of driving) or long (50-300 m)")
    p.add_argument("--out", default="recordings", help="folder for the recordings (default: recordings/)")
    p.add_argument("--no-record", action="store_true", help="drive without recording")
    p.add_argument("--keep-only-accepted", action="store_true",
                   help="keep only episodes that meet the acceptance bound (0.3 m / 1 deg)")
    p.add_argument("--jpeg-quality", type=_int_in(1, 100), default=90, help="camera JPEG quality in the recording")
    p.add_argument("--north-up", action="store_true", help="north-up view instead of heading-up (V toggles)")
    p.add_argument("--size", default="1280x720", help="window size WxH (default 1280x720)")
    p.add_argument("--fps-cap", type=_int_in(0, 1000), default=60, help="frame limiter, 0 for none (default 60)")
    p.add_argument("--max-frames", type=_int_in(1, 10**9), default=None, help="stop (saving) after N frames (tests, benchmarks)")
    p.add_argument("--headless", action="store_true", help="no window (SDL dummy video driver)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance a fixed 2 ticks per frame instead of following wall time (deterministic)")
    p.add_argument("--screenshot", default=None, help="save the last frame as a PNG")
    p.add_argument("--json", action="store_true", help="print a JSON summary at the end")
    p.add_argument("--steering", choices=("latch", "centre"), default="latch",
                   help="latch: keys step the wheel and it stays where it was left (default); centre: it "
                        "returns to straight when the keys are released")
    p.add_argument("--speed-limit", type=float, default=8.0, metavar="KMH",
                   help="speed limiter in km/h (default 8; 0 for none); Shift limits to 3 km/h")
    model = p.add_mutually_exclusive_group()
    model.add_argument("--model", default=None, metavar="CKPT",
                       help="a trained checkpoint folder: Tab engages the model (through the MPC and the safety "
                            "supervisor, which may refuse and says why); any driving key takes over at once "
                            "(default: the shipped models/parkpilot-cpu when this checkout has it)")
    model.add_argument("--no-model", action="store_true", help="drive without a model (Tab does nothing)")
    p.add_argument("--vehicle", choices=("sim", "sim-can", "can"), default="sim",
                   help="sim: the simulator; sim-can: the simulated car's ECUs on a virtual CAN bus, driven "
                        "through CanVehicle; can: the real car (README: Running on a real car)")
    p.add_argument("--can-interface", default=None,
                   help="--vehicle can: python-can interface (socketcan, pcan, kvaser, ...; default: python-can's config)")
    p.add_argument("--can-channel", default=None, help="--vehicle can: channel (can0, PCAN_USBBUS1, ...)")
    p.add_argument("--can-profile", default=None, metavar="CAR.toml", help="--vehicle can: car profile (DBC, latencies)")
    p.add_argument("--cameras", default=None, metavar="CAMERAS.toml",
                   help="--vehicle can: camera sources and calibration (README: Running on a real car)")
    p.add_argument("--nmea", default=None, metavar="DEVICE",
                   help="--vehicle can: GNSS from an NMEA receiver (serial device or file) instead of CAN")
    p.add_argument("--nmea-datum", default=None, metavar="LAT,LON",
                   help="with --nmea: latitude and longitude (deg) of the scene's origin")
    p.set_defaults(func=run)


def _size(text: str) -> tuple[int, int]:
    from parkpilot.errors import ConfigError
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"expected WxH, e.g. 1280x720, got {text!r}", field="--size") from None
    if w < 960 or h < 600:
        raise ConfigError(f"window must be at least 960x600, got {text}", field="--size")
    return w, h


def run(args: argparse.Namespace) -> int:
    from parkpilot.app.session import DriveOptions, DriveSession
    from parkpilot.app.window import AppConfig, DriveApp

    from parkpilot.paths import output_dir, output_file
    w, h = _size(args.size)
    if not args.no_record:
        output_dir(args.out, field="--out")          # one line and exit 2 before any window opens
    if args.screenshot:
        output_file(args.screenshot, field="--screenshot", suffixes=(".png",))
    if not (math.isfinite(args.speed_limit) and args.speed_limit >= 0):
        from parkpilot.errors import ConfigError
        raise ConfigError(f"expected km/h >= 0, got {args.speed_limit}", field="--speed-limit")
    if args.model is None and not args.no_model:
        from parkpilot.paths import shipped_model
        args.model = shipped_model()
    options = DriveOptions(scene=args.scene, seed=args.seed, range=args.range, out=args.out,
                           record=not args.no_record, keep_only_accepted=args.keep_only_accepted,
                           jpeg_quality=args.jpeg_quality, model=args.model,
                           steering=args.steering, speed_limit_kmh=args.speed_limit or None,
                           **_vehicle_options(args))
    session = DriveSession(options)
    config = AppConfig(size=(w, h), view_width=max(w - 480, 480), heading_up=not args.north_up,
                       fps_cap=args.fps_cap, lockstep=args.lockstep, headless=args.headless)
    try:
        app = DriveApp(session, config)
    except Exception as exc:                 # no display, bad driver: nothing was recorded yet
        session.close(save=False)
        from parkpilot.errors import ConfigError
        raise ConfigError(f"cannot open the window ({exc}); on a machine without a display use "
                          "--headless", field="display") from None
    summary = app.run(max_frames=args.max_frames, screenshot=args.screenshot)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{len(summary['saved'])} episode(s) saved in {args.out}" if options.record else "not recorded")
    return 0


def _vehicle_options(args: argparse.Namespace) -> dict:
    """DriveOptions for --vehicle (sim: none, so older sessions are unchanged)."""
    vehicle = getattr(args, "vehicle", "sim")
    if vehicle == "sim":
        return {}
    if vehicle == "can":
        from parkpilot.vehicle.can import CanVehicleConfig
        datum = None
        if args.nmea_datum:
            from parkpilot.errors import ConfigError
            try:
                datum = tuple(float(v) for v in args.nmea_datum.split(","))
                assert len(datum) == 2
            except (ValueError, AssertionError):
                raise ConfigError(f"expected LAT,LON in degrees, got {args.nmea_datum!r}", field="--nmea-datum") from None
        return {"vehicle": vehicle, "can": CanVehicleConfig(interface=args.can_interface, channel=args.can_channel,
                                                            profile=args.can_profile, cameras=args.cameras,
                                                            nmea=args.nmea, nmea_datum=datum)}
    return {"vehicle": vehicle}


def _int_in(lo: int, hi: int):
    """argparse type: an integer in [lo, hi] (argparse turns the error into one usage line, exit 2)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected {lo}..{hi}, got {v}")
        return v
    return parse
