"""How every command and benchmark reports figures: a readable table, then one JSON line.

With ``--json`` the last line of standard output is one JSON object (or list), so scripts
can take ``tail -n 1``; the human-readable lines always come before it.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from optctl.core.errors import UserError


def _plain(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no inf/nan; null says "not measured / unbounded"
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return _plain(value.item())
    return value


def table(rows: Mapping[str, Any], title: str | None = None) -> str:
    """Two aligned columns, numbers rounded for a person to read."""
    width = max((len(k) for k in rows), default=0)
    lines = [title, "-" * len(title)] if title else []
    for key, value in rows.items():
        if isinstance(value, float):
            text = f"{value:.4g}"
        elif isinstance(value, list | tuple) and len(value) > 6:
            text = f"[{len(value)} items]"
        else:
            text = str(value)
        lines.append(f"{key:<{width}}  {text}")
    return "\n".join(lines)


def emit(figures: Any, as_json: bool, text: str | None = None, stream=None) -> None:
    """Print ``text`` (or a table of ``figures``), then the JSON line if asked."""
    stream = stream or sys.stdout
    if text is None and isinstance(figures, Mapping):
        text = table(figures)
    if text:
        print(text, file=stream)
    if as_json:
        print(json.dumps(_plain(figures), separators=(",", ":")), file=stream)
    stream.flush()


#: the file types matplotlib writes without extras (``--plot``, ``report --out``)
FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def output_file(path: str | Path, option: str, suffixes: tuple[str, ...] = (".png",)) -> Path:
    """Check a file a command is about to write, before any work: not an existing folder,
    its folder exists, its extension is one of ``suffixes`` (the writer picks the format by
    it); a mistake is a :class:`UserError` naming ``option``, the path and the fix."""
    path = Path(path)
    kinds = " or ".join([", ".join(suffixes[:-1]), suffixes[-1]] if len(suffixes) > 1
                        else suffixes)
    if path.is_dir():
        raise UserError(f"{option} {path}: is a folder; give a file name, e.g. "
                        f"{path / ('out' + suffixes[0])}")
    if path.suffix.lower() not in suffixes:
        what = f"extension {path.suffix!r}" if path.suffix else "no extension"
        raise UserError(f"{option} {path}: {what}; expected a {kinds} file name")
    parent = path.parent
    if not parent.is_dir():
        state = "is not a folder" if parent.exists() else "does not exist"
        raise UserError(f"{option} {path}: folder {parent} {state}")
    return path


def output_folder(path: str | Path, option: str) -> Path:
    """Create the folder a command writes into (and its parents) or say why it cannot."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{option} {path}: is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as problem:
        raise UserError(f"{option} {path}: cannot create the folder: "
                        f"{problem.strerror or problem}") from None
    return path
