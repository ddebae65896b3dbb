"""A test helper: every inode each file of a folder has had while a job ran. An atomic rename gives a file a
new inode, so a name seen with two inodes was written twice (a second writer, or work redone)."""
from __future__ import annotations

import threading
import time
from pathlib import Path


class InodeWatch(threading.Thread):
    """Polls ``folder`` for files matching ``pattern`` every 5 ms from :meth:`start` to :meth:`finish`."""

    def __init__(self, folder: Path, pattern: str):
        super().__init__(daemon=True)
        self.folder, self.pattern, self.inodes, self.stop = Path(folder), pattern, {}, threading.Event()

    def run(self):
        while not self.stop.is_set():
            for p in list(self.folder.glob(self.pattern)) if self.folder.exists() else []:
                try:
                    inode = p.stat().st_ino
                except FileNotFoundError:  # gone since the listing (a temp file renamed): not seen
                    continue
                self.inodes.setdefault(p.name, set()).add(inode)
            time.sleep(0.005)

    def finish(self) -> dict[str, set[int]]:
        """Stop polling -> file name -> the inodes it had."""
        self.stop.set()
        self.join()
        return self.inodes
