"""The demo's robot by hand, on your own reward table: writes DIR/robot.toml (the end-to-end
robot's config: fast simulated thermal timing, the paper's +x task, the CAN interface) and prints
the commands that start sma-sim, the synthetic camera and softgaitd on it, each in its own
terminal, with how to watch, break a limb and change the surface. The command lines are the ones
the tests run (tests/harness/robot.py), so they stay true.

  .venv/bin/python tests/harness/by_hand.py DIR [--rewards CSV] [--surface CSV] [--interface vcan0]
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path, help="the robot's folder (config, state, logs)")
    ap.add_argument("--rewards", type=Path, help="the surface the camera simulates (a CSV)")
    ap.add_argument("--surface", type=Path, help="a second table, switched to on SIGUSR1")
    ap.add_argument("--interface", default="vcan0", help="the CAN interface (default vcan0)")
    args = ap.parse_args()
    # The harness reads the interface when it is imported.
    os.environ["SOFTGAIT_VCAN"] = args.interface
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from harness import PAPER, Robot, read_rewards
    from harness.robot import BOARD_ARGS

    rewards = (args.rewards or PAPER).resolve()
    for table in (rewards, args.surface):
        if table is None:
            continue
        try:
            read_rewards(table.read_text(), str(table))
        except (OSError, UnicodeDecodeError, ValueError) as e:
            sys.exit(f"by_hand: {table}: {e}")
    robot = Robot(args.dir.resolve(), service="softgait/by-hand")
    extra = ["--surface-change", f"signal={args.surface.resolve()}"] if args.surface else []
    try:
        boards = robot.boards_argv(*BOARD_ARGS)
    except FileNotFoundError as e:
        sys.exit(f"by_hand: {e}")

    def show(argv: list[str]) -> str:
        return " ".join(shlex.quote(a) for a in argv)

    print(f"# wrote {robot.config}: the e2e robot's config on {args.interface}")
    print(f"# the CAN interface, once (root): ip link add dev {args.interface} type vcan && "
          f"ip link set up {args.interface}")  # fmt: skip
    print("# 1. the simulated SMA board (limbs 1-3 on node 1, channels 0-2):")
    print(show(boards))
    print(f"# 2. the synthetic camera on {rewards.name} (ground truth: {robot.truth}):")
    print(show(robot.camera_argv(*extra, rewards=rewards)))
    print("# 3. the daemon (it explores once the camera's first pose is fresh, then walks +x):")
    print(show([str(Path(boards[0]).with_name("softgaitd")), "--config", str(robot.config)]))
    cli = show([str(Path(boards[0]).with_name("softgait"))])
    on = show(["--config", str(robot.config)])
    print(f"# watch:          {cli} watch {on}")
    print(f"# the rewards:    {cli} rewards {on}")
    print(f"# break limb 2:   echo 1.1:open-circuit >> {robot.control}   (repair: 1.1:clear)")
    if args.surface:
        print("# new surface:    pkill -USR1 -f 'softgait-vision sim'")
    return 0


if __name__ == "__main__":
    sys.exit(main())
