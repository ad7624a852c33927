"""What a run may use and what it is estimated to use: :class:`Item`,
:class:`Estimate` and :class:`Limits` (the machine's memory, the work bound).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from adjointdoc.choices import DEFAULT_MAX_WORK, MEMORY_FRACTION
from adjointdoc.errors import ValidationError

__all__ = ["DEFAULT_MAX_WORK", "MEMORY_FRACTION", "Item", "Estimate", "Limits", "format_gb"]


GB = 1e9
#: address space the interpreter and the numerical libraries take before any array
#: (measured: about 0.65 GB of VmSize with NumPy, SciPy, Numba, xarray and netCDF4 loaded)
LIBRARY_ADDRESS_SPACE = 1.0e9


# ================================================================= results
@dataclass(frozen=True)
class Item:
    """One memory or work item of an estimate.

    Parameters
    ----------
    what : str
        Human description, with its sizes.
    amount : float
        Bytes (memory) or operations (work); may be ``inf`` for sizes beyond a double.
    keys : tuple of str
        Scenario keys (or options such as ``maxiter``) the item grows with.
    ns : float
        Cost of one counted unit in ns (work items only); the item's operations are
        ``amount * ns``.
    """

    what: str
    amount: float
    keys: tuple[str, ...] = ()
    ns: float = 1.0

    @property
    def operations(self) -> float:
        """Work of the item, operations of 1 ns (``amount * ns``)."""
        return self.amount * self.ns


@dataclass(frozen=True)
class Estimate:
    """Memory and work items of one command (see the module docstring)."""

    memory: tuple[Item, ...]
    work: tuple[Item, ...]
    label: str = "the run"

    @property
    def memory_bytes(self) -> float:
        """Upper estimate of the peak memory, bytes (the sum of the memory items)."""
        return _total(i.amount for i in self.memory)

    @property
    def operations(self) -> float:
        """Total work, operations of 1 ns of one core."""
        return _total(i.operations for i in self.work)

    @property
    def seconds(self) -> float:
        """Estimated wall time on one core, s."""
        return self.operations * 1e-9

    def largest(self, kind: str) -> Item:
        """The largest memory (``kind="memory"``) or work item."""
        if kind == "memory":
            return max(self.memory, key=lambda i: i.amount)
        return max(self.work, key=lambda i: i.operations)


def _total(values) -> float:
    t = 0.0
    for v in values:
        t += v
    return t


# =================================================================== limits
def _read_int(path: str) -> float | None:
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError:
        return None
    return float(text) if text.isdigit() else None


def _physical_memory() -> tuple[float, str]:
    """Memory this process may use: the machine's, or a smaller cgroup limit."""
    try:
        mem = float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        source = f"the computer's {mem / GB:.3g} GB"
    except (ValueError, OSError, AttributeError):  # not POSIX
        mem, source = 8 * GB, "an assumed 8 GB"
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        cg = _read_int(path)
        if cg is not None and cg < mem:
            mem, source = cg, f"the container's memory limit of {cg / GB:.3g} GB"
    return mem, source


def _address_space() -> float | None:
    """The soft address-space limit (``ulimit -v``), bytes, or None."""
    try:
        # lazy: POSIX only
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        return None
    return None if soft == resource.RLIM_INFINITY else float(soft)


@dataclass(frozen=True)
class Limits:
    """Memory and work bounds of one command.

    Parameters
    ----------
    memory_bytes : float
        Largest planned peak memory, bytes.
    work : float
        Largest planned work, operations.
    memory_source : str
        Where the memory bound comes from, for the messages.
    """

    memory_bytes: float
    work: float = DEFAULT_MAX_WORK
    memory_source: str = "the given limit"

    @classmethod
    def default(cls, max_memory_gb: float | None = None,
                max_work: float | None = None) -> Limits:
        """Limits from the command-line options, or the machine's defaults.

        The default memory bound is :data:`MEMORY_FRACTION` of the machine's memory
        (or of a smaller container limit), and never more than the address-space
        limit (``ulimit -v``) left after :data:`LIBRARY_ADDRESS_SPACE`.

        Raises
        ------
        ValidationError
            If an option is not a positive finite number.
        """
        for name, v in (("--max-memory-gb", max_memory_gb), ("--max-work", max_work)):
            if v is not None and not (isinstance(v, int | float) and not isinstance(v, bool)
                                      and math.isfinite(v) and v > 0):
                example = "16" if name == "--max-memory-gb" else f"{DEFAULT_MAX_WORK:.0e}"
                raise ValidationError(
                    f"{name} {v!r} must be a positive finite number (e.g. {name} {example})"
                )
        work = DEFAULT_MAX_WORK if max_work is None else float(max_work)
        if max_memory_gb is not None:
            return cls(float(max_memory_gb) * GB, work, "--max-memory-gb")
        mem, source = _physical_memory()
        limit, text = MEMORY_FRACTION * mem, f"{MEMORY_FRACTION:g} of {source}"
        vm = _address_space()
        if vm is not None:
            room = MEMORY_FRACTION * max(0.0, vm - LIBRARY_ADDRESS_SPACE)
            if room < limit:
                limit = room
                text = (f"{MEMORY_FRACTION:g} of the address-space limit (ulimit -v) of "
                        f"{vm / GB:.3g} GB less {LIBRARY_ADDRESS_SPACE / GB:g} GB for the "
                        f"libraries")
        return cls(limit, work, text)


def format_gb(b: float) -> str:
    """A byte count in GB for the messages (3 significant digits)."""
    return f"{b / GB:.3g} GB" if math.isfinite(b) else "more than a double can count"
