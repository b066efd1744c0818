"""`softgait-vision`: sim (synthetic camera), aruco (real camera), calibrate, echo."""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .log import logger, say
from .pose import DEFAULT_SERVICE

EXIT_USAGE = 2
EXIT_FAILURE = 1


class UsageError(Exception):
    """A bad option value; printed as `softgait-vision: error: ...` with exit code 2."""


def _positive_float(name: str) -> type:
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (v > 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"{name} must be > 0, got {text!r}")
        return v

    parse.__name__ = name
    return parse  # type: ignore[return-value]


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _probability(text: str) -> float:
    v = _nonneg_float(text)
    if v > 1:
        raise argparse.ArgumentTypeError(f"expected a probability in 0..1, got {text!r}")
    return v


def _add_service_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--service",
        help=f"iceoryx2 service name (default {DEFAULT_SERVICE})",
    )
    p.add_argument(
        "--iceoryx2-config",
        type=Path,
        metavar="FILE",
        help="iceoryx2 config file; pass the daemon's, or both sides may never meet",
    )


def _version() -> str:
    """The installed distribution's version (pyproject.toml's), as `--version` prints it."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("softgait-vision")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="softgait-vision",
        description="Robot poses for the softgait daemon over iceoryx2 shared memory.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser(
        "sim",
        help="synthetic camera: watch the SMA boards on CAN, publish the simulated pose",
        description="A simulator standing in for a camera: it decodes the boards' status frames, "
        "integrates the robot's pose from a ground-truth reward table and publishes it.",
    )
    _add_service_options(sim)
    sim.add_argument(
        "--rewards",
        type=Path,
        required=True,
        metavar="CSV",
        help="ground-truth reward table (from,to,dx,dy,dtheta; dtheta in degrees)",
    )
    sim.add_argument(
        "--can-interface",
        default="socketcan",
        help="python-can interface: socketcan (default) or virtual (tests)",
    )
    sim.add_argument("--can-channel", default="vcan0", help="CAN channel (default vcan0)")
    limbs = sim.add_mutually_exclusive_group()
    limbs.add_argument(
        "--limb",
        action="append",
        metavar="NODE:CHANNEL",
        help="limb 1, 2, ... in order (repeat); default 1:0 1:1 1:2",
    )
    limbs.add_argument(
        "--robot-config",
        type=Path,
        metavar="TOML",
        help="take the limbs from a softgaitd config's [[limb]] entries, and its [pose] "
        "service and iceoryx2_config unless given here",
    )
    sim.add_argument(
        "--rate",
        type=float,
        default=60.0,
        metavar="HZ",
        help="camera frame rate, 30..120 Hz (default 60)",
    )
    sim.add_argument(
        "--noise-xy",
        type=_nonneg_float,
        default=0.0,
        metavar="SIGMA",
        help="standard deviation of x and y noise, table units",
    )
    sim.add_argument(
        "--noise-theta",
        type=_nonneg_float,
        default=0.0,
        metavar="DEG",
        help="standard deviation of theta noise, degrees",
    )
    sim.add_argument(
        "--latency-ms", type=_nonneg_float, default=0.0, help="capture-to-publish delay"
    )
    sim.add_argument(
        "--dropout", type=_probability, default=0.0, metavar="P", help="probability a frame is lost"
    )
    sim.add_argument(
        "--outliers",
        type=_probability,
        default=0.0,
        metavar="P",
        help="probability a frame shows a wrong pose",
    )
    sim.add_argument(
        "--outlier-distance",
        type=_nonneg_float,
        default=10.0,
        help="how far an outlier is off, table units (default 10)",
    )
    sim.add_argument(
        "--surface-change",
        action="append",
        default=[],
        metavar="SECONDS=CSV",
        help="from SECONDS after start, use this reward table; signal=CSV: only when the "
        "camera gets SIGUSR1, which switches to the next table given here (repeatable)",
    )
    sim.add_argument(
        "--coincidence-ms",
        type=_nonneg_float,
        default=25.0,
        help="limb changes this close together are one transition (default 25)",
    )
    sim.add_argument(
        "--start",
        type=float,
        nargs=3,
        default=[0.0, 0.0, 0.0],
        metavar=("X", "Y", "THETA_DEG"),
        help="the robot's initial pose",
    )
    sim.add_argument(
        "--initial-state",
        metavar="STATE",
        help="assume the robot stands in STATE (e.g. 000) and publish at once; by default the "
        "state is unknown, and nothing is published, until every limb has reported",
    )
    sim.add_argument(
        "--map",
        type=Path,
        metavar="TOML",
        help="the table and its obstacles (the daemon's map): report every collision of the "
        "robot's disc with an obstacle or the table's edge (logged, counted, in --truth-csv); "
        "SIGHUP reads the file again (a bad file is logged and the map in use kept)",
    )
    sim.add_argument(
        "--truth-csv",
        type=Path,
        metavar="FILE",
        help="write the ground-truth trajectory (transitions and frames)",
    )
    sim.add_argument(
        "--duration",
        type=_positive_float("--duration"),
        metavar="SECONDS",
        help="stop after this long (default: until SIGTERM/SIGINT)",
    )
    sim.add_argument("--seed", type=int, help="random seed for noise, dropouts and outliers")
    sim.add_argument("--source-id", type=int, default=1, help="Pose.source_id (default 1)")

    aruco = sub.add_parser(
        "aruco",
        help="real camera: track an ArUco marker on the robot and publish its pose",
        description="Detects the robot's ArUco marker in a V4L2 camera or a video file and "
        "publishes its planar pose on the table, from a homography fixed by four reference "
        "markers at known table positions.",
    )
    _add_service_options(aruco)
    aruco.add_argument(
        "--source", required=True, help="camera index (0), device (/dev/video0) or video file"
    )
    aruco.add_argument("--dictionary", default="DICT_4X4_50", help="ArUco dictionary")
    aruco.add_argument("--robot-id", type=int, default=0, help="the robot's marker id")
    aruco.add_argument(
        "--reference",
        action="append",
        required=True,
        metavar="ID:X:Y",
        help="a reference marker's id, the table position of its centre and the angle of its x "
        "axis from the table's (default 0); three or more with --reference-size, else four",
    )
    aruco.add_argument(
        "--reference-size",
        type=_positive_float("--reference-size"),
        metavar="SIDE",
        help="side of the reference markers' black square, table units: the homography is then "
        "fitted to every visible reference corner, so any three references do",
    )
    aruco.add_argument(
        "--calibration",
        type=Path,
        metavar="FILE",
        help="OpenCV camera calibration (camera_matrix, distortion_coefficients), e.g. from "
        "`softgait-vision calibrate`: the detected corners are undistorted",
    )
    aruco.add_argument(
        "--corner-refinement",
        default="contour",
        choices=["none", "subpix", "contour", "apriltag"],
        help="ArUco corner refinement (default contour: measured best under blur)",
    )
    aruco.add_argument(
        "--max-homography-age",
        type=_nonneg_float,
        default=5.0,
        metavar="SECONDS",
        help="with too few references in view, keep using the last homography this long "
        "(default 5), while the references still seen agree with it",
    )
    aruco.add_argument(
        "--max-reference-error",
        type=_positive_float("--max-reference-error"),
        default=2.0,
        metavar="PX",
        help="a reference corner further than this from the homography is off it: left out of "
        "the fit, or the kept homography dropped (default 2 pixels)",
    )
    aruco.add_argument(
        "--no-roi",
        dest="roi",
        action="store_false",
        help="search the whole frame every time, not first near the markers' last positions",
    )
    aruco.add_argument(
        "--heading-offset",
        type=float,
        default=0.0,
        metavar="DEG",
        help="angle from the marker's x axis to the robot's forward axis",
    )
    aruco.add_argument("--source-id", type=int, default=2, help="Pose.source_id (default 2)")
    aruco.add_argument("--max-frames", type=int, help="stop after this many frames")
    aruco.add_argument(
        "--print", dest="print_poses", action="store_true", help="also print each pose"
    )

    cal = sub.add_parser(
        "calibrate",
        help="calibrate a camera from views of a printed ChArUco board",
        description="Shows a ChArUco board to the camera (or reads a video of one), collects "
        "views in which enough of it is seen, and writes OpenCV's calibration file for "
        "`aruco --calibration`. Move the board around the image, tilted, between views.",
    )
    cal.add_argument("--source", help="camera index (0), device (/dev/video0) or video file")
    cal.add_argument(
        "--board", default="7x5", metavar="COLSxROWS", help="squares of the board (default 7x5)"
    )
    cal.add_argument(
        "--square",
        type=_positive_float("--square"),
        default=30.0,
        metavar="MM",
        help="printed side of a square (default 30)",
    )
    cal.add_argument(
        "--marker",
        type=_positive_float("--marker"),
        default=22.0,
        metavar="MM",
        help="printed side of a marker (default 22)",
    )
    cal.add_argument("--dictionary", default="DICT_4X4_50", help="the board's ArUco dictionary")
    cal.add_argument("--output", type=Path, metavar="FILE", help="calibration file to write")
    cal.add_argument("--views", type=int, default=20, help="views to collect (default 20)")
    cal.add_argument(
        "--every",
        type=_nonneg_float,
        default=0.5,
        metavar="SECONDS",
        help="at least this long between views from a camera (default 0.5)",
    )
    cal.add_argument(
        "--board-image",
        type=Path,
        metavar="PNG",
        help="write the board to print to this file and exit (print at 100 %% scale)",
    )
    cal.add_argument("--px-per-square", type=int, default=200, help="for --board-image")

    echo = sub.add_parser("echo", help="print the poses on the service, their rate and latency")
    _add_service_options(echo)
    echo.add_argument("--count", type=int, help="stop after this many poses")
    echo.add_argument("--duration", type=_positive_float("--duration"), metavar="SECONDS")
    echo.add_argument(
        "--every",
        type=_positive_float("--every"),
        default=1.0,
        metavar="SECONDS",
        help="print rate and latency this often (default 1 s)",
    )
    echo.add_argument("--json", action="store_true", help="one JSON object per pose")
    return parser


def _run_sim(args: argparse.Namespace) -> int:
    import can

    log = logger("sim")

    from .map import read_map
    from .rewards import Pose2, RewardTable
    from .sim import (
        DEFAULT_LIMBS,
        CameraModel,
        GroundTruth,
        SurfaceChange,
        SyntheticCamera,
        TruthWriter,
        limbs_from_robot_config,
        parse_limb,
        pose_service_from_robot_config,
        publisher_sink,
    )
    from .socketcan import SocketcanReader
    from .transport import PosePublisher, Shutdown

    table = RewardTable.from_csv(args.rewards)
    table_map = read_map(args.map) if args.map else None
    if args.robot_config:
        limbs = limbs_from_robot_config(args.robot_config)
        service, iox_config = pose_service_from_robot_config(args.robot_config)
        if args.service is None and service is not None:
            args.service = service
        if args.iceoryx2_config is None:
            args.iceoryx2_config = iox_config
    elif args.limb:
        limbs = [parse_limb(t) for t in args.limb]
    else:
        limbs = DEFAULT_LIMBS
    if args.service is None:
        args.service = DEFAULT_SERVICE
    changes = []
    for spec in args.surface_change:
        at, sep, path = spec.partition("=")
        at_s: float | None
        try:
            at_s = None if at == "signal" else float(at)
        except ValueError:
            at_s = -1.0
        if not sep or not path or not (at_s is None or (at_s >= 0 and math.isfinite(at_s))):
            raise UsageError(
                f"--surface-change {spec!r}: expected SECONDS=CSV or signal=CSV, e.g. 60=ice.csv"
            )
        changes.append(SurfaceChange(at_s, RewardTable.from_csv(path)))
    x, y, theta_deg = args.start
    if not all(math.isfinite(v) for v in args.start):
        raise UsageError(f"--start {x} {y} {theta_deg}: the initial pose must be finite")
    truth = GroundTruth(
        table, limbs, start=Pose2(x, y, math.radians(theta_deg)),
        coincidence_ms=args.coincidence_ms, initial=args.initial_state, map=table_map,
    )  # fmt: skip
    for change in changes:
        GroundTruth(change.table, limbs)  # the same limb count, checked before starting
    camera = CameraModel(
        rate_hz=args.rate, noise_xy=args.noise_xy, noise_theta_deg=args.noise_theta,
        latency_ms=args.latency_ms, dropout=args.dropout, outlier_rate=args.outliers,
        outlier_distance=args.outlier_distance, seed=args.seed,
    )  # fmt: skip
    bus: Any
    try:
        # The status frames 0x180 + node; on SocketCAN straight from a CAN_RAW socket (the
        # camera's hot path: see softgait_vision.socketcan), else through python-can.
        if args.can_interface == "socketcan":
            bus = SocketcanReader(args.can_channel, 0x180, 0x780)
        else:
            bus = can.Bus(
                interface=args.can_interface, channel=args.can_channel,
                can_filters=[{"can_id": 0x180, "can_mask": 0x780, "extended": False}],
            )  # fmt: skip
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise UsageError(
            f"cannot open CAN {args.can_interface} channel {args.can_channel!r}: {e}"
        ) from None
    status = 0
    truth_file = open(args.truth_csv, "w", newline="") if args.truth_csv else None
    try:
        with PosePublisher(
            args.service,
            args.iceoryx2_config,
            node_name="softgait-vision-sim",
            source_id=args.source_id,
        ) as publisher:
            cam = SyntheticCamera(
                bus, truth, camera, publisher_sink(publisher), surface_changes=changes,
                truth_writer=TruthWriter(truth_file) if truth_file else None,
                log=lambda m: say(log, m),
                read_map=(lambda: read_map(args.map)) if args.map else None,
            )  # fmt: skip
            log.info(
                f"{len(limbs)} limbs on {args.can_interface}:"
                f"{args.can_channel}, {args.rate:g} Hz, publishing on {args.service!r}"
                + (
                    f"; map {args.map}: {len(table_map.circles)} circles, "
                    f"{len(table_map.polygons)} polygons, robot radius {table_map.robot_radius:g}"
                    if table_map
                    else ""
                ),
            )
            # A surface change when the user wants it, not at a time guessed in advance (and a
            # SIGUSR1 with no table left is logged, not the default's death of the camera).
            signal.signal(
                signal.SIGUSR1, lambda _sig, _frame: cam.request_surface_change("on SIGUSR1")
            )
            signal.signal(signal.SIGHUP, lambda _sig, _frame: cam.request_map_reload("on SIGHUP"))
            if changes:
                log.info(
                    f"SIGUSR1 (kill -USR1 {os.getpid()}) switches to the next "
                    "--surface-change table"
                )
            try:
                cam.run(args.duration)
            except (KeyboardInterrupt, Shutdown):
                pass  # SIGINT / SIGTERM: report and leave the `with`, which removes the node
            except (can.CanError, OSError) as e:
                log.error(f"error: CAN {args.can_channel}: {e}")
                status = 1
            collisions = f"{len(truth.collisions)} collisions, " if table_map else ""
            log.info(
                f"{len(truth.transitions)} transitions, "
                f"{cam.frames_published} poses published, {cam.bad_frames} bad status frames, "
                f"{collisions}state {truth.state}, pose "
                f"({truth.pose.x:.3f}, {truth.pose.y:.3f}, "
                f"{math.degrees(truth.pose.theta):.2f} deg)",
            )
    finally:
        bus.shutdown()
        if truth_file:
            truth_file.close()
    return status


def _run_aruco(args: argparse.Namespace) -> int:
    from .aruco import ArucoTracker, parse_reference, run_tracker
    from .calibration import CameraCalibration

    refs = [parse_reference(r) for r in args.reference]
    calibration = CameraCalibration.load(args.calibration) if args.calibration else None
    tracker = ArucoTracker(
        args.dictionary, args.robot_id, refs, reference_size=args.reference_size,
        heading_offset_deg=args.heading_offset, calibration=calibration,
        corner_refinement=args.corner_refinement, max_homography_age_s=args.max_homography_age,
        max_reference_error_px=args.max_reference_error, roi=args.roi,
    )  # fmt: skip
    return run_tracker(
        tracker,
        args.source,
        args.service,
        args.iceoryx2_config,
        source_id=args.source_id,
        max_frames=args.max_frames,
        print_poses=args.print_poses,
    )


def _run_calibrate(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from .aruco import FrameSource
    from .calibration import BoardSpec, calibrate_from_frames, parse_board, write_board_image

    cols, rows = parse_board(args.board)
    spec = BoardSpec(cols, rows, args.square, args.marker, args.dictionary)
    spec.board()  # a bad dictionary or size fails before any camera is opened

    calibrate_log = logger("calibrate")

    def log(message: str) -> None:
        say(calibrate_log, message)

    if args.board_image:
        write_board_image(spec, args.board_image, args.px_per_square)
        log(
            f"wrote {args.board_image}: a {cols}x{rows} board; print it so that a square is "
            f"{args.square:g} mm and a marker {args.marker:g} mm, and glue it flat"
        )
        return 0
    if not args.source or not args.output:
        raise UsageError("--source and --output are needed (or --board-image to print a board)")
    if args.views < 3:
        raise UsageError(f"--views must be >= 3, got {args.views}")
    if not args.output.parent.is_dir():
        raise UsageError(f"--output {args.output}: no such folder {args.output.parent}")
    cam = FrameSource(args.source, log)
    last_view = -math.inf

    def next_frame() -> np.ndarray | None:
        nonlocal last_view
        while True:
            got = cam.read()
            if got is None:
                return None
            frame, capture_ns = got
            # A camera gives many near-identical frames: take one every --every seconds.
            if cam.is_file or capture_ns / 1e9 - last_view >= args.every:
                last_view = capture_ns / 1e9
                return frame

    started = time.monotonic()
    try:
        result = calibrate_from_frames(
            spec, next_frame, views=args.views, min_views=min(6, args.views), log=log
        )
    except KeyboardInterrupt:
        log("interrupted: nothing written")
        return 1
    finally:
        cam.release()
    c = result.calibration
    c.save(
        args.output,
        nr_of_frames=result.views,
        board=f"{cols}x{rows} ChArUco {args.dictionary}",
        square_size=float(args.square),
        marker_size=float(args.marker),
    )
    k, d = c.camera_matrix, c.distortion.ravel()
    log(
        f"{result.views} views of {result.frames} frames in {time.monotonic() - started:.0f} s: "
        f"reprojection error {c.rms_px:.3f} px, fx {k[0, 0]:.1f} fy {k[1, 1]:.1f} "
        f"cx {k[0, 2]:.1f} cy {k[1, 2]:.1f}, k1 {d[0]:.4f} k2 {d[1]:.4f}; wrote {args.output}"
    )
    if c.rms_px is not None and c.rms_px > 1.0:
        log("a reprojection error above 1 px: blurred views, or a board that is not flat?")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from .rewards import RewardTableError
    from .sim import SimConfigError
    from .transport import (
        PoseTransportError,
        PublisherSlotsFull,
        Shutdown,
        install_termination_handler,
    )

    install_termination_handler()
    if args.command in ("aruco", "echo") and args.service is None:
        args.service = DEFAULT_SERVICE  # sim may take it from --robot-config first
    import iceoryx2

    # iceoryx2's warnings (e.g. "No config file was loaded") are noise here; IOX2_LOG_LEVEL wins.
    iceoryx2.set_log_level_from_env_or(iceoryx2.LogLevel.Error)
    try:
        if args.command == "sim":
            return _run_sim(args)
        if args.command == "aruco":
            return _run_aruco(args)
        if args.command == "calibrate":
            return _run_calibrate(args)
        if args.command == "echo":
            from .echo import run_echo

            if args.count is not None and args.count <= 0:
                raise UsageError(f"--count must be > 0, got {args.count}")
            return run_echo(
                args.service,
                args.iceoryx2_config,
                count=args.count,
                duration_s=args.duration,
                every=args.every,
                as_json=args.json,
            )
    except PublisherSlotsFull as e:
        # Not a usage error: the arguments are fine, the service is full (e.g. a second camera).
        logger(args.command).error(f"error: {e}")
        return EXIT_FAILURE
    except (UsageError, RewardTableError, SimConfigError, PoseTransportError, ValueError) as e:
        logger(args.command).error(f"error: {e}")
        return EXIT_USAGE
    except Shutdown:
        return 0
    except KeyboardInterrupt:
        return 0
    parser.error(f"unknown command {args.command!r}")
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
