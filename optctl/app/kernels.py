"""numba's on-disk kernel cache: is it cold (the first run compiles for about a minute)?

Every hot kernel is ``@njit(cache=True)``: the first call of each compiles it (a few
seconds, about a minute for the whole stack) and writes ``<module>.<kernel>-<line>.py311.nbi``
(the index) and ``.nbc`` (the machine code) to ``__pycache__`` next to the module, or
under ``$NUMBA_CACHE_DIR``; later runs load them in milliseconds. Editing a module makes
its cache stale (numba keys it by the source file's time stamp and size).

:func:`cold_kernels` asks numba's own cache, without compiling anything, which of the
kernels a run compiles have no usable entry: no index, an index of another numba version
or of an older source file, or entries for another CPU or bytecode only. ``optctl run``
announces the compilation on stderr when there are any (:func:`announce_compilation`).
"""

from __future__ import annotations

import types
from collections.abc import Iterator
from typing import TextIO

from numba.core.caching import NullCache
from numba.core.dispatcher import Dispatcher

import optctl.control.collision_guard
import perception.fusion
import perception.inflation
import perception.raycast
import perception.scan_matcher
import perception.sonar_mapper
import perception.vision.kernels
import planning.fitting
import planning.footprint
import planning.grid_search
import planning.lattice
import robot_io.sim.camera
import robot_io.sim.raycast

#: the modules that hold numba kernels (tests/app/test_kernels.py checks none is missed)
KERNEL_MODULES: tuple[types.ModuleType, ...] = (
    optctl.control.collision_guard,
    perception.fusion,
    perception.inflation,
    perception.raycast,
    perception.scan_matcher,
    perception.sonar_mapper,
    perception.vision.kernels,
    planning.fitting,
    planning.footprint,
    planning.grid_search,
    planning.lattice,
    robot_io.sim.camera,
    robot_io.sim.raycast,
)

#: kernels a run compiles only when it needs them (jump-point search for the ``plan``
#: command, the heading lattice where the footprint must turn in a tight place, whole-image
#: HSV for ``optctl vision``, rasterizing a scene to a grid, the scan matcher's correlative
#: search for ``optctl map --localize``, the whole-map search of a relocalization): a warm
#: cache may lack them
ON_DEMAND = frozenset({
    "planning.grid_search._free", "planning.grid_search._jump_straight",
    "planning.grid_search._jump", "planning.grid_search._jps", "planning.lattice._search",
    "perception.vision.kernels.hsv_image", "robot_io.sim.raycast.rasterize_kernel",
    "perception.scan_matcher.correlate", "perception.scan_matcher.score_poses",
})

NOTICE = "optctl: compiling kernels (once, ~1 min) ..."


def kernels() -> Iterator[tuple[str, Dispatcher]]:
    """(qualified name, dispatcher) of every cached kernel of :data:`KERNEL_MODULES`, once
    each, named by the module that binds it. ``inline="always"`` ones are left out: they
    are compiled into their callers and never cached on their own."""
    seen: set[int] = set()
    for module in KERNEL_MODULES:
        for name, value in vars(module).items():
            if not isinstance(value, Dispatcher) or id(value) in seen:
                continue
            seen.add(id(value))
            if value.targetoptions.get("inline", "never") == "always":
                continue
            if not isinstance(getattr(value, "_cache", None), NullCache):
                yield f"{module.__name__}.{name}", value


def is_cached(dispatcher: Dispatcher) -> bool | None:
    """Has numba's cache an entry this process can load for ``dispatcher`` (any signature)?
    None when the dispatcher does not cache or numba's cache internals are not the ones
    this was written against (numba 0.59 - 0.6x)."""
    try:
        cache = dispatcher._cache
        index = cache._cache_file._load_index()  # {} when missing, stale or another version
        codegen = dispatcher.targetctx.codegen()
        return any(key == cache._index_key(key[0], codegen) for key in index)
    except Exception:  # noqa: BLE001 - a private API: unknown rather than a failed run
        return None


def cold_kernels() -> list[str]:
    """The kernels a run compiles (all but :data:`ON_DEMAND`) that numba will compile rather
    than load from its cache. Empty when all are cached, or when that cannot be told."""
    return [name for name, dispatcher in kernels()
            if name not in ON_DEMAND and is_cached(dispatcher) is False]


def announce_compilation(stream: TextIO | None) -> bool:
    """Write :data:`NOTICE` to ``stream`` when the cache is cold; True if it was written."""
    if stream is None or not cold_kernels():
        return False
    stream.write(NOTICE + "\n")
    stream.flush()
    return True
