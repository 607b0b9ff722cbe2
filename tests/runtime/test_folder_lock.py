"""The folder lock long jobs take: refused while held, released when its holder ends."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from swim_flow.folder_lock import FolderBusyError, lock_folder


def test_lock_is_exclusive_names_its_holder_and_is_released_on_close(tmp_path: Path) -> None:
    held = lock_folder(tmp_path / "run", "training")
    with pytest.raises(FolderBusyError, match=r"run: another training \(pid \d+\) is writing into this folder"):
        lock_folder(tmp_path / "run", "generation")
    held.close()
    lock_folder(tmp_path / "run", "generation").close()


def test_a_killed_holder_leaves_no_stale_lock(tmp_path: Path) -> None:
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from swim_flow.folder_lock import lock_folder; "
         f"h = lock_folder({str(tmp_path)!r}, 'generation'); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderBusyError, match=rf"another generation \(pid {holder.pid}\)"):
            lock_folder(tmp_path, "training")
    finally:
        holder.kill()
        holder.wait()
    lock_folder(tmp_path, "training").close()  # the kernel dropped the dead process's lock
