"""Reading TOML files (scenario and study files) with every failure a
:class:`~adjointdoc.errors.ConfigError`.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from adjointdoc.errors import ConfigError
from adjointdoc.paths import MAX_SCENARIO_BYTES, MAX_TOML_BYTES, read_regular_file

__all__ = ["read_toml"]

#: the byte-order mark some editors put at the start of UTF-8 text; TOML has no use for it
BOM = "\ufeff"


def read_toml(path: str | Path, what: str, *, max_bytes: int | None = None) -> dict[str, Any]:
    """Parse a TOML file, turning every way it can be unreadable into a :class:`ConfigError`.

    Parameters
    ----------
    path : path
        The file: it must be a readable regular file (a FIFO, a device or a folder
        is refused before anything is read, so nothing blocks).
    what : str
        Names the file in the messages (``"scenario file"``, ``"study file"``).
    max_bytes : int, optional
        The largest file read; default :data:`~adjointdoc.paths.MAX_SCENARIO_BYTES`
        (1 MB) for a scenario file, :data:`~adjointdoc.paths.MAX_TOML_BYTES` (16 MB)
        otherwise.

    Notes
    -----
    A UTF-8 byte-order mark at the start of the file is dropped.
    """
    p = Path(path)
    if max_bytes is None:
        max_bytes = MAX_SCENARIO_BYTES if what == "scenario file" else MAX_TOML_BYTES
    data = read_regular_file(p, what, max_bytes=max_bytes, error=ConfigError,
                             hint="give the path of a TOML file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"{what} {p} is not UTF-8 text (byte {e.start} is 0x{e.object[e.start]:02x}); "
            f"TOML files are UTF-8, so save it with that encoding"
        ) from None
    try:
        return tomllib.loads(text.removeprefix(BOM))
    except ValueError as exc:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ConfigError(f"{what} {p} is not valid TOML: {exc}") from None
