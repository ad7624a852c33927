"""The public API: ``adjointdoc.__all__``, its one page ``docs/api.md``, and a cheap import."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import adjointdoc

API = Path(__file__).parents[1] / "docs" / "api.md"
ENTRY = re.compile(r"^- `([A-Za-z_][A-Za-z0-9_]*)` \(`(adjointdoc[a-z_.]*)`\): \S")


def api_page() -> dict[str, str]:
    """Name -> module of every entry of docs/api.md (each a line of its own)."""
    entries = [ENTRY.match(line) for line in API.read_text(encoding="utf-8").splitlines()]
    names = [m.group(1) for m in entries if m]
    assert len(names) == len(set(names)), "a name is listed twice"
    return {m.group(1): m.group(2) for m in entries if m}


def test_the_api_page_lists_exactly_the_public_names():
    page = api_page()
    assert sorted(page) == sorted(adjointdoc.__all__)


def test_every_public_name_is_where_the_page_says():
    for name, module in api_page().items():
        obj = getattr(adjointdoc, name)
        if module != "adjointdoc":
            assert getattr(sys.modules[module], name) is obj, name
        assert obj.__doc__ or not callable(obj), f"{name} has no docstring"


def test_an_unknown_name_is_an_attribute_error():
    try:
        adjointdoc.solve_adjoint_docs  # noqa: B018
    except AttributeError as e:
        assert "solve_adjoint_docs" in str(e)
    else:
        raise AssertionError("no AttributeError")


def test_importing_the_package_loads_no_numpy():
    code = "import sys, adjointdoc; print('numpy' in sys.modules, len(adjointdoc.__all__))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", str(len(adjointdoc.__all__))]
