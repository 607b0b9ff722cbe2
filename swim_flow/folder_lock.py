"""An exclusive lock on a folder that a long job writes into (a dataset, a training run).

Why: two jobs pointed at one folder do not fail, they interleave. A second training into the same
``--out`` starts its ``metrics.csv`` afresh while the first keeps appending at its own offset, and
both write the same checkpoints. The lock is ``flock`` on ``FOLDER/.lock``, so it goes away with
the process that held it (a killed job leaves no stale lock behind), and the file names the pid of
the holder so the refusal can say who it is.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO

from swim_flow.errors import UserError

LOCK_FILE = ".lock"


class FolderBusyError(UserError):
    """Another live process holds the folder's lock."""


def lock_folder(root: str | Path, job: str) -> IO[str]:
    """Take ``root``'s lock for ``job`` ("training", "generation", ...) or raise FolderBusyError.

    Returns the open lock file: keep it open while writing, ``close()`` it (or end the process)
    to release. ``root`` is created if missing."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    path = root / LOCK_FILE
    fh = open(path, "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        holder = fh.read().strip() or "?"
        fh.close()
        raise FolderBusyError(f"{root}: another {holder} is writing into this folder ({path}); "
                              f"wait for it to end or choose another folder") from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"{job} (pid {os.getpid()})\n")
    fh.flush()
    return fh
