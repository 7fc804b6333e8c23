"""Atomic publication of the output folder; flexarm deletes only files it wrote.

A run builds its new tree in a staging folder beside the output folder,
``.<name>.staging-<pid>``: hard links of the entries it keeps (the tasks it does not
run, the trajectory cache, files flexarm did not write), then its tasks' files. The
manifest (``.flexarm-manifest.json``) lists every file flexarm wrote with its size and
SHA-256. One ``renameat2(RENAME_EXCHANGE)`` swaps the two folders, so the output folder
is at every instant the previous tree or the new one. The previous tree, now at the
staging path, loses the files its manifest proves flexarm's and second links of files
still published; anything else stays, and the log says so. A user's file where a task
writes is kept beside it as ``<name>.not-flexarm``. The next run empties the staging
folders of runs that died (SIGKILL, power loss) the same way.

Tests inject faults through ``FLEXARM_TEST_FAULT``: ``kill:N`` (SIGKILL before the N-th
change to the file system, from 1), ``oserror:N`` (an OSError there) or ``count:FILE``
(write the number of changes and the index of the swap to FILE as JSON).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import errno
import hashlib
import json
import os
import re
import shutil
import signal
import stat
from collections.abc import Callable, Iterator
from pathlib import Path

from flexarm_drake import __version__
from flexarm_drake.io import write_json_atomic

MANIFEST = ".flexarm-manifest.json"
# Present in a staging folder while its run is building it: everything in it is flexarm's.
BUILDING_MARKER = ".flexarm-building"
FOREIGN_SUFFIX = ".not-flexarm"
FAULT_VARIABLE = "FLEXARM_TEST_FAULT"
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _alive(pid: int) -> bool:
    try:
        with contextlib.suppress(PermissionError):  # alive, another user's
            os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def file_digest(path: Path) -> dict:
    """{"size": bytes, "sha256": hex} of the regular file at ``path`` (not followed)."""
    digest = hashlib.sha256()
    descriptor = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    with os.fdopen(descriptor, "rb") as stream:
        if not stat.S_ISREG(os.fstat(stream.fileno()).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        size = 0
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
            size += len(block)
    return {"size": size, "sha256": digest.hexdigest()}


def read_manifest(folder: Path) -> dict:
    """{relative path: {"size", "sha256"}} of ``folder``'s manifest; {} if none or unreadable."""
    path = folder / MANIFEST
    try:
        if not stat.S_ISREG(path.lstat().st_mode):
            return {}
        files = json.loads(path.read_text())["files"]
        return {str(key): dict(value) for key, value in files.items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def proven_flexarm_file(folder: Path, relative: str, manifest: dict) -> bool:
    """True if ``folder/relative`` is a regular file the manifest lists with this content."""
    entry = manifest.get(relative)
    try:
        return entry is not None and file_digest(folder / relative) == {
            key: entry.get(key) for key in ("size", "sha256")
        }
    except OSError:
        return False


def _walk(folder: Path) -> Iterator[str]:
    """Relative paths of every non-folder entry under ``folder`` (links not followed)."""
    for root, dirs, files in os.walk(folder, followlinks=False):
        base = Path(root)
        for name in files + [d for d in dirs if (base / d).is_symlink()]:
            yield (base / name).relative_to(folder).as_posix()


class FaultInjector:
    """Counts the changes publication makes to the file system (``FLEXARM_TEST_FAULT``)."""

    def __init__(self, enabled: bool = True) -> None:
        spec = os.environ.get(FAULT_VARIABLE, "") if enabled else ""
        self.kind, _, value = spec.partition(":")
        self.at = int(value) if self.kind in ("kill", "oserror") and value.isdigit() else None
        self.count_file = value if self.kind == "count" else None
        self.steps = 0
        self.swap_step: int | None = None

    def step(self, what: str) -> None:
        self.steps += 1
        if self.at == self.steps:
            if self.kind == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            raise OSError(errno.EIO, f"injected fault at step {self.steps} ({what})")

    def report(self) -> None:
        if self.count_file:
            Path(self.count_file).write_text(
                json.dumps({"steps": self.steps, "swap": self.swap_step})
            )


@dataclasses.dataclass
class Staging:
    """A new output tree being built beside ``out_dir`` (see `prepare`)."""

    out_dir: Path
    path: Path
    log: Callable[[str], None]
    faults: FaultInjector
    own: dict = dataclasses.field(default_factory=dict)  # carried flexarm files
    foreign: dict = dataclasses.field(default_factory=dict)  # rel -> stat of the original
    swapped: bool = False


def _exchange(first: Path, second: Path) -> bool:
    """Swap two folders atomically (Linux renameat2); False where unsupported."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    result = renameat2(
        _AT_FDCWD, os.fsencode(first), _AT_FDCWD, os.fsencode(second), _RENAME_EXCHANGE
    )
    if result == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(first), None, str(second))


def _fsync_folder(folder: Path) -> None:
    descriptor = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def clean_stale(out_dir: Path, faults: FaultInjector, log: Callable[[str], None]) -> None:
    """Empty the staging folders of dead runs of ``out_dir`` (of what is proven flexarm's).

    A run killed amid the two-rename swap (where RENAME_EXCHANGE is missing) left the
    previous tree as ``<staging>.old`` and no output folder: it is renamed back."""
    pattern = re.compile(re.escape(f".{out_dir.name}.staging-") + r"(\d+)(\.old)?")
    if not out_dir.parent.is_dir():
        return
    for entry in sorted(out_dir.parent.iterdir()):
        match = pattern.fullmatch(entry.name)
        if match is None or not entry.is_dir() or entry.is_symlink():
            continue
        # This process's own can only be a leftover: its new staging comes after this.
        pid = int(match.group(1))
        if pid != os.getpid() and _alive(pid):
            continue
        if match.group(2) and not os.path.lexists(out_dir):
            faults.step(f"restore {entry.name}")
            os.rename(entry, out_dir)
            log(f"restored {out_dir.name} from {entry.name}, left by an interrupted run")
        elif _empty_folder(entry, out_dir, faults, log):
            log(f"removed {entry.name}, left by an interrupted run")


def _empty_folder(
    folder: Path, live: Path, faults: FaultInjector, log: Callable[[str], None]
) -> bool:
    """Delete what flexarm can prove it wrote in ``folder``; True if the folder is gone.

    A file is flexarm's if the folder is still being built (its marker is there), if the
    folder's manifest lists it with this content, or if it is a second link of a file in
    the live output folder ``live``.
    """
    building = (folder / BUILDING_MARKER).exists()
    manifest = read_manifest(folder)
    live_files = set()
    if live.is_dir() and not live.is_symlink():
        for relative in _walk(live):
            with contextlib.suppress(OSError):
                info = (live / relative).lstat()
                live_files.add((info.st_dev, info.st_ino))
    kept = []
    for relative in sorted(_walk(folder)):
        if relative in (MANIFEST, BUILDING_MARKER):
            continue
        path = folder / relative
        ours = building or proven_flexarm_file(folder, relative, manifest)
        if not ours:
            with contextlib.suppress(OSError):
                info = path.lstat()
                ours = (info.st_dev, info.st_ino) in live_files
        if ours:
            faults.step(f"unlink {relative}")
            path.unlink()
        else:
            kept.append(relative)
    for name in (MANIFEST, BUILDING_MARKER):
        if (folder / name).exists() and not kept:
            faults.step(f"unlink {name}")
            (folder / name).unlink()
    for root, _, _ in sorted(os.walk(folder), key=lambda item: -len(item[0])):
        with contextlib.suppress(OSError):  # not empty: it holds a kept file
            faults.step(f"rmdir {root}")
            os.rmdir(root)
    if kept:
        log(
            f"kept {folder} because it holds files flexarm did not write: "
            + ", ".join(kept[:5])
            + (f" and {len(kept) - 5} more" if len(kept) > 5 else "")
        )
    return not folder.exists()


def prepare(
    out_dir: Path, *, replaced: Callable[[str], bool], log: Callable[[str], None]
) -> Staging:
    """Create the staging folder of ``out_dir`` (which need not exist), holding what
    the new tree keeps: every entry but flexarm's files for which ``replaced(relative
    path)`` is True (those this run rewrites or drops). ``log`` takes one line a note."""
    faults = FaultInjector()
    clean_stale(out_dir, faults, log)
    path = out_dir.parent / f".{out_dir.name}.staging-{os.getpid()}"
    staging = Staging(out_dir, path, log, faults)
    faults.step("mkdir staging")
    path.mkdir()
    try:
        (path / BUILDING_MARKER).touch()
        if out_dir.is_dir():
            with contextlib.suppress(OSError):
                os.chmod(path, stat.S_IMODE(out_dir.stat().st_mode))
            _carry_over(staging, replaced)
    except BaseException:
        discard(staging)
        raise
    return staging


def _carry_over(staging: Staging, replaced: Callable[[str], bool]) -> None:
    out_dir, path = staging.out_dir, staging.path
    manifest = read_manifest(out_dir)
    for root, _, _ in os.walk(out_dir, followlinks=False):
        (path / Path(root).relative_to(out_dir)).mkdir(exist_ok=True)
    for relative in _walk(out_dir):
        if relative == MANIFEST:
            continue
        ours = proven_flexarm_file(out_dir, relative, manifest)
        if ours and replaced(relative):
            continue
        target = relative
        if not ours and re.fullmatch(r"trajectories|task\d", relative):
            # A link or file where flexarm writes a folder: keep it, out of the way.
            target = _free_name(path, relative)
            staging.log(f"kept {relative} (not written by flexarm) as {target}")
        staging.faults.step(f"link {relative}")
        _link_or_copy(out_dir / relative, path / target)
        if ours:
            staging.own[relative] = manifest[relative]
        else:
            staging.foreign[target] = (out_dir / relative).lstat()


def _free_name(folder: Path, relative: str) -> str:
    candidate = relative + FOREIGN_SUFFIX
    number = 2
    while os.path.lexists(folder / candidate):
        candidate = f"{relative}{FOREIGN_SUFFIX}-{number}"
        number += 1
    return candidate


def _link_or_copy(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(source, target, follow_symlinks=False)
    except OSError:  # a file system without hard links
        if source.is_symlink():
            os.symlink(os.readlink(source), target)
        elif source.is_file():
            shutil.copy2(source, target, follow_symlinks=False)


def publish(staging: Staging) -> None:
    """Write the manifest, swap the staging folder into place, then empty the old tree.
    SIGINT and SIGTERM wait until the swap and the clean-up are done."""
    faults = staging.faults
    _keep_overwritten_foreign_files(staging)
    files = {}
    for relative in sorted(_walk(staging.path)):
        if relative in (MANIFEST, BUILDING_MARKER) or relative in staging.foreign:
            continue
        files[relative] = staging.own.get(relative) or file_digest(staging.path / relative)
    faults.step("write manifest")
    write_json_atomic(
        staging.path / MANIFEST, {"written_by": f"flexarm-drake {__version__}", "files": files}
    )
    for root, _, _ in os.walk(staging.path):
        _fsync_folder(Path(root))
    faults.step("remove building marker")
    (staging.path / BUILDING_MARKER).unlink()
    blocked = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, blocked)
    try:
        out_dir = staging.out_dir
        faults.swap_step = faults.steps + 1
        faults.step("swap")
        if not os.path.lexists(out_dir):
            os.rename(staging.path, out_dir)
        elif not _exchange(staging.path, out_dir):
            # Where RENAME_EXCHANGE is missing: not atomic (a moment without out_dir).
            retired = staging.path.with_name(staging.path.name + ".old")
            os.rename(out_dir, retired)
            os.rename(staging.path, out_dir)
            os.rename(retired, staging.path)
        staging.swapped = True
        _fsync_folder(out_dir.parent)
        try:
            _empty_folder(staging.path, out_dir, faults, staging.log)
        except OSError as error:  # published; the next run finishes the clean-up
            staging.log(f"could not empty {staging.path.name} yet ({error})")
        faults.report()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _keep_overwritten_foreign_files(staging: Staging) -> None:
    """A task wrote where the user had a file: keep the user's as ``<name>.not-flexarm``."""
    for relative, original in list(staging.foreign.items()):
        with contextlib.suppress(FileNotFoundError):
            if os.path.samestat((staging.path / relative).lstat(), original):
                continue
        target = _free_name(staging.path, relative)
        staging.faults.step(f"keep {relative}")
        _link_or_copy(staging.out_dir / relative, staging.path / target)
        del staging.foreign[relative]
        staging.foreign[target] = original
        staging.log(f"kept {relative} (not written by flexarm) as {target}")


def discard(staging: Staging) -> None:
    """Remove the staging folder of a run that will not publish."""
    if staging.path.exists():
        if not staging.swapped:  # everything in it is this run's
            (staging.path / BUILDING_MARKER).touch()
        _empty_folder(staging.path, staging.out_dir, FaultInjector(enabled=False), staging.log)
