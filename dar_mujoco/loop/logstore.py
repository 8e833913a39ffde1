"""Where a single run's log lives while it is made and written: in memory, or, past
STREAM_BYTES, in a file the OS writes out.

A long run's log (the loop's row buffer, then the columns derived from it after the run) would
otherwise be held in memory whole, more than once. Past STREAM_BYTES, its arrays are carved out
of one scratch file mapped into memory (`Scratch`):

- the file is made in the scratch folder (the run's own hidden staging folder under `dar run`
  and `dar compare`, so on the disk of --out; elsewhere the temporary folder, $TMPDIR) and
  unlinked at once: nothing is left on disk, however the process ends;
- its whole size (the buffer and the derived columns) is reserved before the run starts
  (posix_fallocate): a disk too small is one line before any step, not a crash in the middle;
- the loop hands back the pages of the rows it has written (`release`, after every segment), and
  so does the log's writer after each chunk of rows (results.write_log): the OS writes them out
  and the process holds a segment's rows and a chunk of each column, not the log.

The arrays are plain numpy arrays (views of the mapping), so the compiled loop, the metrics,
the figures and a caller of `simulate` use them as any other; the mapping goes when the last of
them does.
"""

from __future__ import annotations

import math
import mmap
import os
import tempfile
from pathlib import Path

import numpy as np

from ..errors import DarError
from ..files import free_space

# bytes: a single run's log buffer larger than this lives in a scratch file (a 7 s run logged at
# every step takes 30 MB, the default log a tenth of that: both stay in memory)
STREAM_BYTES = 64 * 2**20
CHUNK_ROWS = 1 << 16  # rows of the log computed, or written to log.npz, at a time
PAGE = mmap.PAGESIZE


class ScratchError(DarError):
    """The scratch file of a long run's log cannot be made (the disk full, the folder missing):
    `why` says so after the path it was wanted in (`folder`)."""

    def __init__(self, folder: Path, why: str) -> None:
        super().__init__(f"{folder}: {why}")
        self.folder, self.why = folder, why


def row_chunks(rows: int) -> list[slice]:
    """Rows 0 .. rows - 1 as slices of CHUNK_ROWS rows (the last one shorter)."""
    return [slice(a, min(a + CHUNK_ROWS, rows)) for a in range(0, rows, CHUNK_ROWS)]


def _round_up(n: int) -> int:
    return -(-n // PAGE) * PAGE


class Scratch:
    """An unlinked file of `nbytes` (reserved on disk) in `folder` (None: the temporary
    folder), mapped into memory; `array` carves float arrays out of it, page-aligned."""

    def __init__(self, nbytes: int, folder: str | Path | None = None) -> None:
        where = Path(folder) if folder is not None else Path(tempfile.gettempdir())
        self.size = max(_round_up(nbytes), PAGE)
        need = f"the run's log needs {self.size / 1e6:,.0f} MB of scratch"
        try:
            fd, path = tempfile.mkstemp(prefix=".dar-log-", dir=where)
        except OSError as exc:
            raise ScratchError(where, f"cannot write ({need}: {exc.strerror or exc})") from None
        try:
            os.unlink(path)
            if hasattr(os, "posix_fallocate"):
                os.posix_fallocate(fd, 0, self.size)
            else:  # pragma: no cover - not on Linux
                os.ftruncate(fd, self.size)
            self._map = mmap.mmap(fd, self.size)
        except OSError as exc:
            why = f"cannot write ({need}: {exc.strerror or exc}; {free_space(where)})"
            raise ScratchError(where, why) from None
        finally:
            os.close(fd)
        self._used = 0

    def array(self, shape: tuple[int, ...], dtype=np.float64) -> np.ndarray:
        """A new zeroed array of `shape` in the file (ValueError when it does not fit)."""
        dtype = np.dtype(dtype)
        count = math.prod(shape)
        start = _round_up(self._used)
        if start + count * dtype.itemsize > self.size:
            raise ValueError(f"scratch of {self.size} bytes: no room for {shape} {dtype}")
        self._used = start + count * dtype.itemsize
        return np.frombuffer(self._map, dtype, count=count, offset=start).reshape(shape)

    def release(self) -> None:
        """Hand the pages written so far to the OS (they stay in the file: a later read brings
        them back)."""
        self._map.madvise(mmap.MADV_DONTNEED)


def release_pages(arrays) -> None:
    """Hand back the pages of the scratch files that any of `arrays` lives in (none for arrays
    in memory)."""
    seen = set()
    for array in arrays:
        base = array
        while isinstance(base, np.ndarray):
            base = base.base
        if isinstance(base, memoryview):
            base = base.obj
        if isinstance(base, mmap.mmap) and id(base) not in seen:
            seen.add(id(base))
            base.madvise(mmap.MADV_DONTNEED)
