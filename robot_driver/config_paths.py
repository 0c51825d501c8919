"""Where the project's configuration files are: the ``config/`` folder and files named in it.

Shared by every package that loads a configuration by name (``pioneer3dx`` for
``config/bases/pioneer3dx.yaml``); it sits beside :mod:`robot_driver.safe_yaml` for the same reason (the
one pure package the others may import) and imports only the standard library.
"""

from __future__ import annotations

import os
from pathlib import Path

#: The source tree's top level (the package is installed editable, see README).
PROJECT_ROOT = Path(__file__).resolve().parent.parent


def config_dir() -> Path:
    """The configuration folder: ``$OMNISERVO_CONFIG`` if set, else ``config/`` of the source tree."""
    env = os.environ.get("OMNISERVO_CONFIG")
    return Path(env) if env else PROJECT_ROOT / "config"


def resolve_config(name_or_path: str | os.PathLike[str], kind: str) -> Path:
    """A configuration file given as a path, or as a name in ``config/<kind>/`` (with or without ``.yaml``).

    ``resolve_config("pioneer3dx", "bases")`` gives ``config/bases/pioneer3dx.yaml``. Raises
    ``FileNotFoundError`` naming every place that was looked at.
    """
    p = Path(name_or_path)
    if p.is_file():
        return p
    folder = config_dir() / kind
    candidates = [folder / p.name, folder / f"{p.name}.yaml", folder / f"{p.name}.yml"]
    for c in candidates:
        if c.is_file():
            return c
    known = sorted(f.stem for f in folder.glob("*.yaml")) if folder.is_dir() else []
    raise FileNotFoundError(
        f"no {kind} configuration {str(name_or_path)!r}: not a file, and not in {folder}"
        + (f" (known: {', '.join(known)})" if known else "")
    )
