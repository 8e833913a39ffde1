"""Writing files so that a reader never sees half of one: the one atomic-write helper, the
hidden temporary names beside a target (short enough for any name the file system takes), the
temporary folders that say whose they are (so a later run can clean up after a killed one),
and the one-line messages of names too long and disks full."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import secrets
import shutil
import socket
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

NAME_MAX = 255  # bytes in one file name (Linux, macOS, Windows alike)
HASH_CHARS = 12  # hex characters of a long name's hash in its temporary names
OWNER_FILE = ".dar-temporary"  # inside a temporary folder: who made it (pid, start time, boot)


def hidden_prefix(name: str, room: int) -> str:
    """'.NAME.' for a temporary name beside NAME with `room` bytes after the prefix; where that
    would not fit in NAME_MAX bytes, '.HASH.' (HASH_CHARS hex of NAME's SHA-256) instead."""
    prefix = f".{name}."
    if len(os.fsencode(prefix)) + room <= NAME_MAX:
        return prefix
    return f".{hashlib.sha256(os.fsencode(name)).hexdigest()[:HASH_CHARS]}."


def hidden_name(path: Path, tag: str) -> Path:
    """A hidden name beside `path`, .NAME.TAG (or .HASH.TAG where that is too long)."""
    path = Path(path)
    return path.with_name(hidden_prefix(path.name, len(os.fsencode(tag))) + tag)


def long_name(path: Path) -> str | None:
    """Why `path` cannot be made (one of its names is over NAME_MAX bytes), or None."""
    for part in Path(path).parts:
        size = len(os.fsencode(part))
        if size > NAME_MAX:
            return f"a name of {size} bytes (at most {NAME_MAX}): {part[:24]}…"
    return None


def free_space(path: Path) -> str:
    """The space free on the file system of `path` (or of the nearest folder above it), e.g.
    '0 bytes free', '12.3 kB free'; 'free space unknown' where it cannot be read."""
    path = Path(path).absolute()
    for folder in (path, *path.parents):
        try:
            free = shutil.disk_usage(folder).free
        except OSError:
            continue
        if free < 1000:
            return f"{free} bytes free"
        for unit in ("kB", "MB", "GB", "TB"):
            free /= 1000
            if free < 1000 or unit == "TB":
                return f"{free:.3g} {unit} free"
    return "free space unknown"


WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)  # the disk (or the quota) full


def cannot_write(path: Path, exc: OSError) -> str:
    """The one line of a write that failed: the path, why, and the free space there."""
    return f"{path}: cannot write ({exc.strerror or exc}; {free_space(path)})"


TEMP_RANDOM = 8  # tempfile's random characters in a temporary name, .NAME.xxxxxxxx


@contextmanager
def atomic(path: Path) -> Iterator[Path]:
    """A temporary name to write a file or a folder to, NAME inside a new hidden folder beside
    `path` (.NAME.xxxxxxxx, made by tempfile.mkdtemp: no other writer, in this process or
    another, gets the same one); when the block ends without an exception it takes `path`'s
    place in one rename and the hidden folder goes, otherwise (an error, Ctrl-C) the hidden
    folder goes with what was written and `path` is left as it was. What is written there keeps
    its name's suffix and gets the mode a plain open or mkdir gives."""
    path = Path(path)
    holder = Path(tempfile.mkdtemp(prefix=hidden_prefix(path.name, TEMP_RANDOM), dir=path.parent))
    tmp = holder / path.name
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        shutil.rmtree(holder, ignore_errors=True)


def write_text(path: Path, text: str) -> None:
    """path's content becomes text, atomically."""
    with atomic(path) as tmp:
        tmp.write_text(text)


# --- temporary folders that say whose they are


def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None


def _start_time(pid: int) -> str | None:
    """A process's start time (clock ticks since boot, /proc/PID/stat field 22), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat[stat.rindex(")") + 2 :].split()[19]


def process_record() -> dict:
    """This process, as a later process can tell whether it is still alive: the host, the boot,
    the pid and the process's start time (a pid is reused; a pid with its start time is not)."""
    return {
        "host": socket.gethostname(),
        "boot_id": _boot_id(),
        "pid": os.getpid(),
        "start_time": _start_time(os.getpid()),
    }


def process_is_dead(record: dict) -> bool:
    """True only when `record` (a process_record) is provably a process of this machine that
    has ended: same host, and another boot, or no process with that pid and start time now.
    False where it cannot be told (another host, no /proc)."""
    mine = process_record()
    if not isinstance(record, dict) or record.get("host") != mine["host"]:
        return False
    if mine["boot_id"] is None or mine["start_time"] is None:
        return False
    if record.get("boot_id") != mine["boot_id"]:
        return isinstance(record.get("boot_id"), str)  # made before this machine last booted
    pid, started = record.get("pid"), record.get("start_time")
    if not isinstance(pid, int) or not isinstance(started, str):
        return False
    return _start_time(pid) != started  # no such process now, or another one under its pid


def _owner(target: Path) -> dict:
    return {"temporary_for": target.name, **process_record()}


def _is_dead(owner: dict, target: Path) -> bool:
    """True only when `owner` (an OWNER_FILE's content) is provably a dead process of this
    machine that made a temporary folder for `target`."""
    if not isinstance(owner, dict) or owner.get("temporary_for") != target.name:
        return False
    return process_is_dead(owner)


def clean_stale(target: Path, where: Path | None = None) -> list[Path]:
    """Remove the temporary folders beside `target` (or in `where`) that dar made for it in a
    process that is now dead (killed, or ended by os._exit): only those whose OWNER_FILE proves
    it. Returns what was removed."""
    target = Path(target)
    parent = Path(where) if where is not None else target.parent
    removed = []
    prefixes = {hidden_prefix(target.name, room) for room in (0, NAME_MAX)}
    try:
        siblings = [p for p in parent.iterdir() if p.name.startswith(tuple(prefixes))]
    except OSError:
        return removed
    for folder in siblings:
        try:
            if folder.is_symlink() or not folder.is_dir():
                continue
            owner = json.loads((folder / OWNER_FILE).read_text())
        except (OSError, ValueError):
            continue
        if _is_dead(owner, target):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def temporary_folder(target: Path, where: Path | None = None) -> Path:
    """A new hidden folder for what becomes `target` (in `where`, default beside it), with the
    mode a plain mkdir gives and an OWNER_FILE naming this process; the stale ones of dead
    processes for the same target are removed first (clean_stale). Call release() on it before
    renaming it into place. OSError where it cannot be made."""
    target = Path(target)
    where = Path(where) if where is not None else target.parent
    clean_stale(target, where)
    tmp = Path(tempfile.mkdtemp(prefix=hidden_prefix(target.name, TEMP_RANDOM), dir=where))
    # mkdtemp makes the folder private (0700); a run directory gets a plain mkdir's mode.
    umask = os.umask(0)
    os.umask(umask)
    try:
        tmp.chmod(0o777 & ~umask)
    except OSError:  # a file system without modes: the folder stays as mkdtemp made it
        pass
    try:
        (tmp / OWNER_FILE).write_text(json.dumps(_owner(target)) + "\n")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return tmp


def release(tmp: Path) -> None:
    """The folder from temporary_folder, less its OWNER_FILE: ready to rename into place."""
    (Path(tmp) / OWNER_FILE).unlink(missing_ok=True)


def unique_hidden(path: Path, tag: str) -> Path:
    """A hidden name beside `path` that no other process picks: .NAME.TAG-RANDOM."""
    return hidden_name(path, f"{tag}-{secrets.token_hex(4)}")
