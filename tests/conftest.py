"""Shared fixtures. Real recordings come from ../shared/data (or $OPTCTL_DATA), never copies."""

from __future__ import annotations

import contextlib
import os
import tty
from pathlib import Path

import pytest

from optctl.app.registry import Config
from optctl.core.bus import Bus

REPO = Path(__file__).resolve().parent.parent


def data_root() -> Path:
    return Path(os.environ.get("OPTCTL_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real recordings and benchmark sets; skips the test when it is absent."""
    root = data_root()
    if not (root / "README.md").is_file():
        pytest.skip(f"real data not found at {root} (set OPTCTL_DATA to its folder)")
    return root


@pytest.fixture
def bus() -> Bus:
    return Bus()


@pytest.fixture(scope="session")
def config() -> Config:
    return Config()


class Pty:
    """A pseudo-terminal standing in for a serial device: write to ``master``, open ``name``."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        self.name = os.ttyname(self.slave)

    def close(self):
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


@pytest.fixture
def pty_port():
    port = Pty()
    yield port
    port.close()
