"""The folder table of docs/design.md, checked on the source: which package may import which.

Pure packages never import the runtime (``omniservo``), the bus (zenoh) or the log format (mcap); the
controller imports numpy only (and the shared YAML loader); ``sim_hw`` speaks the protocols from its own
code, so it never imports the driver's ARCOS or MAVLink modules (the fake rover frames MAVLink with
pymavlink's generated dialect, as a vehicle uses the reference library; the driver's own MAVLink code is
not shared).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: package -> top-level modules (or package.module) it must never import
FORBIDDEN = {
    "vision": {"omniservo", "zenoh", "mcap", "controller", "sim_hw", "serial", "pymavlink"},
    "controller": {"omniservo", "zenoh", "mcap", "vision", "sim_hw", "cv2", "serial", "pymavlink"},
    "robot_driver": {"omniservo", "zenoh", "mcap", "vision", "controller", "sim_hw", "cv2"},
    "sim_hw": {"omniservo", "zenoh", "mcap", "controller", "robot_driver.arcos", "robot_driver.mavlink",
               "robot_driver.arcos_base", "robot_driver.driver"},
}


def imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def banned(name: str, forbidden: set[str]) -> bool:
    return any(name == f or name.startswith(f + ".") for f in forbidden)


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_pure_packages_keep_to_their_imports(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources in {package}/"
    bad = [f"{p.relative_to(ROOT)}:{line}: imports {name}"
           for p in files for line, name in imports(p) if banned(name, FORBIDDEN[package])]
    assert not bad, "\n".join(bad)


def test_the_check_sees_a_forbidden_import(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("import numpy\n\ndef f():\n    from omniservo.paths import resolve_config\n")
    assert [n for _, n in imports(p) if banned(n, FORBIDDEN["vision"])] == ["omniservo.paths"]
    assert not banned("robot_driver.safe_yaml", FORBIDDEN["sim_hw"])
    assert banned("robot_driver.arcos", FORBIDDEN["sim_hw"])
