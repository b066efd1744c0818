"""pytest setup for the daemon's vcan tests: the shared harness (tests/harness) on the path."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "tests"))
