"""Every benchmark imports against the current package layout (they run outside pytest, so
a renamed helper would otherwise go unnoticed until someone benchmarks)."""

from __future__ import annotations

import importlib

import pytest

from benchmarks.__main__ import discover


@pytest.mark.parametrize("name", discover())
def test_benchmark_imports_and_has_a_main(name):
    module = importlib.import_module(f"benchmarks.bench_{name}")
    assert callable(module.main)
