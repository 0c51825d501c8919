"""What every fuzz harness does when run as a script: write its seeds, or fuzz (see run.py)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path


def main(one_input: Callable[[bytes], None], seeds: Callable[[], list[bytes]]) -> None:
    """``--seeds DIR`` writes the harness's starting inputs to DIR; anything else goes to libFuzzer."""
    if len(sys.argv) == 3 and sys.argv[1] == "--seeds":
        folder = Path(sys.argv[2])
        folder.mkdir(parents=True, exist_ok=True)
        for i, s in enumerate(seeds()):
            (folder / f"seed{i}").write_bytes(s)
        return
    import atheris

    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()
