"""pytest setup for the end-to-end scenarios: the harness on the path, an artifacts option."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def pytest_addoption(parser):
    parser.addoption(
        "--artifacts",
        default=None,
        help="copy each robot's logs, config and truth CSVs into this folder",
    )
