"""Files written whole or not at all.

Every result, checkpoint and report the library writes goes to a temporary name beside
its target and is renamed onto it once complete (a rename within one folder is atomic),
so Ctrl-C, ``kill`` or a full disk never leave a half-written file where a finished one
is read, nor replace the last good one with a broken one.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def written_atomically(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` for the block to write; renamed onto ``path``
    when the block finishes, deleted if it raises (``path`` is then left as it was).

    The temporary name keeps ``path``'s suffix (``.agent.tmp.zip``), so writers that pick
    a format from the suffix (matplotlib, imageio, Stable-Baselines3) write the right one.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def write_text_atomically(path: str | os.PathLike, text: str) -> Path:
    """``path`` holding ``text``, never left half written; returns ``path``."""
    with written_atomically(path) as tmp:
        tmp.write_text(text)
    return Path(path)
