"""Telling a cold numba cache (the first run compiles for a minute) from a warm one."""

from __future__ import annotations

import importlib
import io
import json
import re
import sys
from pathlib import Path

import pytest

from optctl.app import kernels
from optctl.app.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_every_module_with_kernels_is_checked():
    found = set()
    for package in ("optctl", "perception", "planning", "robot_io"):
        for path in (ROOT / package).rglob("*.py"):
            if re.search(r"^\s*(@|\w+ = )(nb\.)?njit\(", path.read_text(), re.MULTILINE):
                found.add(".".join(path.relative_to(ROOT).with_suffix("").parts))
    assert found == {m.__name__ for m in kernels.KERNEL_MODULES}


def test_on_demand_kernels_exist():
    names = {name for name, _ in kernels.kernels()}
    assert names >= kernels.ON_DEMAND
    assert len(names - kernels.ON_DEMAND) > 40  # the run's kernels, inline ones left out


@pytest.fixture
def fresh_module(tmp_path, monkeypatch):
    """A module with one cached kernel that was never compiled."""
    (tmp_path / "p10_fresh_kernel.py").write_text(
        "from numba import njit\n\n\n@njit(cache=True)\ndef twice(x):\n    return 2 * x\n\n\n"
        "@njit(cache=True, inline='always')\ndef inlined(x):\n    return x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("p10_fresh_kernel")
    yield module
    sys.modules.pop("p10_fresh_kernel", None)


def test_cold_then_warm(fresh_module, monkeypatch):
    monkeypatch.setattr(kernels, "KERNEL_MODULES", (fresh_module,))
    assert [n for n, _ in kernels.kernels()] == ["p10_fresh_kernel.twice"]
    assert kernels.cold_kernels() == ["p10_fresh_kernel.twice"]
    stream = io.StringIO()
    assert kernels.announce_compilation(stream)
    assert stream.getvalue() == kernels.NOTICE + "\n"
    assert not kernels.announce_compilation(None)  # --quiet: nothing at all
    assert fresh_module.twice(3) == 6  # compiles and writes the cache
    assert kernels.is_cached(fresh_module.twice) is True
    assert kernels.cold_kernels() == []
    stream = io.StringIO()
    assert not kernels.announce_compilation(stream) and stream.getvalue() == ""


def test_a_source_edit_makes_the_cache_cold(fresh_module, monkeypatch):
    assert fresh_module.twice(2) == 4
    assert kernels.is_cached(fresh_module.twice) is True
    path = Path(fresh_module.__file__)
    path.write_text(path.read_text() + "\n# edited\n")  # another size: another stamp
    sys.modules.pop("p10_fresh_kernel")
    edited = importlib.import_module("p10_fresh_kernel")
    assert kernels.is_cached(edited.twice) is False


def test_warmup_leaves_no_kernel_of_a_run_cold(capsys):
    """Compiles what is cold (a short run of the default world), a no-op when warm."""
    assert main(["warmup", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["still_cold"] == [] and kernels.cold_kernels() == []
