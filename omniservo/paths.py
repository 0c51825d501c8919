"""Where the project's files are: the ``config/`` folder and named configuration files.

The functions live in :mod:`robot_driver.config_paths`, so that the pure packages resolve names the same
way without importing the runtime; this module keeps the runtime's name for them.
"""

from __future__ import annotations

from robot_driver.config_paths import PROJECT_ROOT, config_dir, resolve_config

__all__ = ["PROJECT_ROOT", "config_dir", "resolve_config"]
