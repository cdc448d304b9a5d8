"""The HUD sits beside the runtime: no module of carctl.web imports the runtime, the stack
that assembles the car, the simulator or the command line, not even for type checking, and
importing all of carctl.web loads none of them."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import carctl.web

WEB = Path(carctl.web.__file__).parent
FORBIDDEN = ("carctl.runtime", "carctl.stack", "carctl.sim", "carctl.cli")


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{alias.name}" for alias in node.names}
    return names


def test_no_web_module_names_the_runtime() -> None:
    files = sorted(WEB.glob("*.py"))
    assert len(files) > 10
    for path in files:
        bad = {n for n in _imports(path) if n.startswith(FORBIDDEN)}
        assert bad == set(), (path.name, bad)


def test_importing_the_web_loads_no_runtime() -> None:
    code = (
        "import importlib, pkgutil, sys, carctl.web\n"
        "for m in pkgutil.iter_modules(carctl.web.__path__):\n"
        "    importlib.import_module('carctl.web.' + m.name)\n"
        f"print(sorted(m for m in sys.modules if m.startswith({FORBIDDEN!r})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
