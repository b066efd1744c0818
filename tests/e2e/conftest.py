"""pytest setup for the end-to-end scenarios: the harness on the path, an artifacts option."""

import sys
from pathlib import Path

import pytest

# tests/: `import harness` is tests/harness, shared with daemon/tests/vcan.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--artifacts",
        default=None,
        help="copy each robot's logs, config and truth CSVs into this folder",
    )
