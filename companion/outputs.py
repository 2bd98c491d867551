"""Files a run writes at its end (``--summary-json``): checked when the run starts, so a path
that cannot be written is said before the run rather than after it, and the summary is not lost
if the write still fails (the disk filled, the folder went away)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from companion.errors import ConfigError

__all__ = ["check_output_file", "write_or_say"]


def check_output_file(path: str | Path, flag: str) -> Path:
    """``path`` as a Path once its folder exists, it is not itself a folder and it (or, new,
    its folder) is writable; a ConfigError naming ``flag`` otherwise.  Nothing is created."""
    out = Path(path)
    parent = out.parent
    if out.is_dir():
        raise ConfigError(f"{flag} {path}: is a folder, not a file")
    if not parent.is_dir():
        what = "is a file, not a folder" if parent.exists() else "does not exist"
        raise ConfigError(f"{flag} {path}: its folder {parent} {what}")
    if not os.access(out if out.exists() else parent, os.W_OK):
        where = "the file" if out.exists() else f"its folder {parent}"
        raise ConfigError(f"{flag} {path}: {where} is not writable")
    return out


def write_or_say(path: Path, text: str, flag: str, prog: str) -> bool:
    """Write ``text`` to ``path``; on failure say why on stderr and put the text there instead,
    so the run's summary survives.  Returns whether the file was written."""
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        print(f"{prog}: error: {flag} {path}: cannot write: {exc.strerror or exc}; the summary "
              "follows here instead", file=sys.stderr)
        print(text, file=sys.stderr)
        return False
    return True
