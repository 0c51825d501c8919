"""vision/camera.py pinned where the mutation check (benchmarks/mutation.py) found single-line changes
no other test caught."""

from __future__ import annotations
