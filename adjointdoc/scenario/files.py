"""Reading TOML files (scenario and study files) with every failure a
:class:`~adjointdoc.errors.ConfigError`.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from adjointdoc.errors import ConfigError

__all__ = ["read_toml"]


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Parse a TOML file, turning every way it can be unreadable into a :class:`ConfigError`.

    ``what`` names the file in the messages (``"scenario file"``, ``"study file"``).
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"{what} {p} is not UTF-8 text (byte {e.start} is 0x{e.object[e.start]:02x}); "
            f"TOML files are UTF-8, so save it with that encoding"
        ) from None
    except IsADirectoryError:
        raise ConfigError(f"{what} {str(p)!r} is a folder; give the path of a TOML file") \
            from None
    except FileNotFoundError:
        raise ConfigError(f"{what} {str(p)!r} does not exist; give the path of a TOML file") \
            from None
    except OSError as e:
        raise ConfigError(f"cannot read {what} {str(p)!r}: {e.strerror}") from None
    try:
        return tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ConfigError(f"{what} {p} is not valid TOML: {exc}") from None
