"""All of a command's outputs, or none of them: files and folders committed together at the end.

A command collects what it will write (file contents in memory, whole folders as ``name ->
content`` maps) in an :class:`OutputSet`, and commits it only once everything has succeeded::

    with OutputSet() as out:                  # commits on a clean exit, discards on an exception
        out.add_text("result.json", text)
        out.add_bytes("plot.png", png)
        out.add_folder("campaign", {"calibration.toml": project_text, "tracker.csv": tracker_text})

Before any work, a command declares the files it reads (:meth:`OutputSet.add_input`) and claims
its outputs by option (:meth:`OutputSet.claim_file`, :meth:`OutputSet.claim_folder`): an output
that would replace an input (after symbolic links, or the same file under another name), that
another output also names, or that lies on a folder, a device node, a FIFO or a socket is refused
then, in one line naming the option and the file, with nothing written and nothing computed::

    out = OutputSet()
    out.add_input("tracker.toml", "the project file")
    out.claim_file("--json", args.json)       # raises OutputError: --json tracker.toml: ...
    ...                                       # the fit
    with out:
        out.add_text(args.json, text)

An output named through a symbolic link is written to the link's target; the link stays a link.

The commit writes every file to a temporary file in its destination folder (a folder to a
temporary sibling folder), then renames them all onto their targets; an existing folder is
swapped in one ``renameat2(RENAME_EXCHANGE)`` where Linux offers it. While it runs, SIGINT,
SIGTERM and SIGHUP are held back, so a signal lands before the commit (nothing written) or after
it (everything written). A failure at any step (a full disk, a folder that cannot be written)
removes every temporary file and puts back the files already replaced: the targets are left
byte for byte as they were. Temporary names carry the writer's process id
(``.tracker.csv.1234.delta-calib-tmp``), so the leftovers of a process killed by SIGKILL in the
middle of a commit are removed by the next commit into the same folder.

:func:`signals_raise` turns SIGTERM and SIGHUP into :class:`Terminated` (SIGINT already raises
``KeyboardInterrupt``) for the duration of a command, so every ``finally`` runs: temporary
files go, servers and worker processes are stopped.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import shutil
import signal
import stat
import tempfile
from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from types import TracebackType

from identification.errors import IdentificationError

__all__ = [
    "OutputError",
    "OutputSet",
    "TEMPORARY_SUFFIX",
    "Terminated",
    "made_folder",
    "remove_stale_temporaries",
    "signals_raise",
]

#: The suffix of every temporary file or folder an :class:`OutputSet` creates.
TEMPORARY_SUFFIX = ".delta-calib-tmp"
_STALE = re.compile(r"^\..*\.(\d+)\.[^.]*" + re.escape(TEMPORARY_SUFFIX) + r"$")
_HELD_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100

# Read once: temporary files are created 0600, a new output should get the usual mode.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


class OutputError(IdentificationError):
    """An output that cannot be written; every target was left as it was.

    Attributes:
        path: The output at fault.
        reason: Why (``No space left on device``).
        option: The command-line option that named it (``--json``), or None.
    """

    def __init__(self, path: str | PathLike[str], reason: str, option: str | None = None) -> None:
        self.path = str(path)
        self.reason = reason
        self.option = option
        where = f"{option} {self.path}" if option else f"cannot write {self.path}"
        super().__init__(f"{where}: {reason}")


class Terminated(BaseException):
    """SIGTERM or SIGHUP received: raised in the main thread by :func:`signals_raise`.

    Attributes:
        signum: The signal number.
    """

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"terminated by {signal.Signals(signum).name}")


@contextlib.contextmanager
def signals_raise() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise :class:`Terminated`, SIGINT KeyboardInterrupt.

    The previous handlers are restored on exit. Only the main thread can install handlers;
    elsewhere the block runs unchanged.
    """

    def raise_terminated(signum: int, frame: object) -> None:
        raise Terminated(signum)

    previous: dict[int, object] = {}
    try:
        for signum in (signal.SIGTERM, signal.SIGHUP):
            previous[signum] = signal.signal(signum, raise_terminated)
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:
        pass
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP back until the block ends (then they are delivered)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(folder: str | PathLike[str]) -> list[Path]:
    """Remove the temporary files and folders left in ``folder`` by dead writers.

    Returns:
        What was removed.
    """
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        match = _STALE.match(entry.name)
        if match is None or int(match.group(1)) == os.getpid() or _pid_alive(int(match.group(1))):
            continue
        with contextlib.suppress(OSError):
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


@contextlib.contextmanager
def made_folder(path: str | PathLike[str]) -> Iterator[Path]:
    """Make a folder and its missing parents for the block; remove those it made if the block fails.

    For a command that writes files into a folder of its own (a study): a commit that fails on
    a full disk leaves no empty folder behind. Only folders this call created, and only empty
    ones, are removed.
    """
    folder = Path(os.path.abspath(path))
    missing = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    try:
        yield folder
    except BaseException:
        for made in missing:        # deepest first
            with contextlib.suppress(OSError):
                os.rmdir(made)
        raise


def _write_all(fd: int, data: bytes) -> None:
    """Write every byte of ``data`` to ``fd`` (the one place where outputs touch the disk)."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def _new_mode(path: Path, default: int) -> int:
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        return default & ~_UMASK


def _temporary_name(target: Path) -> str:
    return f".{target.name}.{os.getpid()}."


def _write_file(folder: Path, prefix: str, data: bytes, mode: int) -> Path:
    fd, name = tempfile.mkstemp(dir=folder, prefix=prefix, suffix=TEMPORARY_SUFFIX)
    try:
        _write_all(fd, data)
        os.fsync(fd)
        os.fchmod(fd, mode)
    except BaseException:
        os.close(fd)
        os.unlink(name)
        raise
    os.close(fd)
    return Path(name)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2``); False where the system cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(b))


@dataclass
class _Folder:
    files: dict[str, bytes]
    keep_others: bool
    drop: frozenset[str] = frozenset()


@dataclass(frozen=True)
class _Input:
    """A file the command reads: as given, what it is (for messages), where it really is."""

    path: str
    what: str
    real: Path
    identity: tuple[int, int] | None     # (device, inode) when it exists: the same file under another name


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        info = os.stat(path)
    except OSError:
        return None
    return info.st_dev, info.st_ino


def _kind(mode: int) -> str | None:
    """What a file that is not a regular file is, in words; None for a regular file."""
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return None if stat.S_ISREG(mode) else "not a regular file"


def _resolve(path: str | PathLike[str]) -> Path:
    """The absolute path a write to ``path`` lands on: symbolic links followed (a dangling one: its target)."""
    return Path(os.path.realpath(path))


class OutputSet:
    """The outputs of one command, written all together by :meth:`commit`, or not at all.

    Args:
        hold_signals: Hold SIGINT, SIGTERM and SIGHUP back during the commit (main thread only).

    As a context manager it commits on a clean exit and discards on an exception. The inputs
    declared by :meth:`add_input` and the claims of :meth:`claim_file` and :meth:`claim_folder`
    are checked before any work; every ``add_*`` checks its target again.
    """

    def __init__(self, *, hold_signals: bool = True) -> None:
        self._files: dict[Path, bytes] = {}
        self._folders: dict[Path, _Folder] = {}
        self._hold_signals = hold_signals
        self._inputs: list[_Input] = []
        self._claimed_files: dict[Path, str] = {}      # target -> the option that named it
        self._claimed_folders: dict[Path, str] = {}
        self.committed = False

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if kind is None:
            self.commit()
        else:
            self.discard()

    def __len__(self) -> int:
        return len(self._files) + len(self._folders)

    @property
    def paths(self) -> tuple[Path, ...]:
        """The targets collected so far, files then folders, absolute (symbolic links followed)."""
        return (*self._files, *self._folders)

    # ---- before any work: the inputs, and the outputs claimed by option ----------------------

    def add_input(self, path: str | PathLike[str], what: str = "an input of this command") -> None:
        """Declare a file the command reads: no output of this set may replace it.

        Args:
            path: The file, as the user named it.
            what: What it is, for the message (``the project file``, ``measurement tracker's data``).
        """
        real = _resolve(path)
        self._inputs.append(_Input(str(path), what, real, _identity(real)))

    def _input_at(self, target: Path) -> _Input | None:
        identity = _identity(target)
        for item in self._inputs:
            if item.real == target or (identity is not None and item.identity == identity):
                return item
        return None

    def _check_file(self, target: Path, option: str | None, given: str | PathLike[str], *, need_folder: bool) -> None:
        """Refuse a file target that is an input, a folder or a special file (or in a missing folder)."""
        item = self._input_at(target)
        if item is not None:
            named = "" if item.path == str(given) else f": {item.path}"
            raise OutputError(given, f"is an input of this command ({item.what}{named}); an output never replaces "
                              "an input", option)
        try:
            info = os.stat(target)
        except FileNotFoundError:
            info = None
        except OSError as err:
            raise OutputError(given, f"cannot be resolved: {err.strerror}", option) from err
        if info is not None:
            kind = _kind(info.st_mode)
            if kind is not None:
                raise OutputError(given, f"is {kind}; outputs are written to regular files only", option)
        if need_folder and not target.parent.is_dir():
            raise OutputError(given, f"the folder {target.parent} does not exist", option)

    def _check_overlap(self, target: Path, option: str, given: str | PathLike[str], *, folder: bool) -> None:
        for claimed, other in (*self._claimed_files.items(), *self._claimed_folders.items()):
            if claimed == target:
                raise OutputError(given, f"is also the output of {other}; every output needs its own file", option)
        for claimed, other in self._claimed_folders.items():
            if claimed in target.parents:
                raise OutputError(given, f"lies inside {claimed}, the folder {other} writes whole", option)
        if folder:
            for claimed, other in self._claimed_files.items():
                if target in claimed.parents:
                    raise OutputError(given, f"holds {claimed}, the output of {other}; a folder is written whole",
                                      option)

    def claim_file(self, option: str, path: str | PathLike[str]) -> Path:
        """Check, before any work, that ``path`` can take the output file of ``option``.

        Refused: an input of the command (after symbolic links, or the same file under another
        name), a file another output claimed or one inside a claimed folder, an existing folder,
        device node, FIFO or socket, a file in a folder that does not exist.

        Returns:
            The file that will be written: a symbolic link's target.

        Raises:
            OutputError: Naming the option and the file, and why.
        """
        target = _resolve(path)
        self._check_overlap(target, option, path, folder=False)
        self._check_file(target, option, path, need_folder=True)
        self._claimed_files[target] = option
        return target

    def claim_folder(
        self, option: str, path: str | PathLike[str], *, replaces: Collection[str] = (), force: bool = False,
    ) -> Path:
        """Check, before any work, that ``path`` can take the folder ``option`` writes whole.

        Args:
            option: The option that names it (``--out``).
            path: The folder; it may be missing (its parent must exist).
            replaces: The names of its files the new folder writes or drops.
            force: Whether the command was told to replace them (``--force``): without it, an
                input of the command among them is refused.

        Returns:
            The folder that will be written: a symbolic link's target.

        Raises:
            OutputError: A file, device or FIFO in its place, a missing parent folder, an
                overlap with another output, or an input it would replace without ``force``.
        """
        target = _resolve(path)
        self._check_overlap(target, option, path, folder=True)
        if target.exists() and not target.is_dir():
            kind = _kind(os.stat(target).st_mode) or "a file"
            raise OutputError(path, f"is {kind}, not a folder", option)
        if not target.parent.is_dir():
            raise OutputError(path, f"the folder {target.parent} does not exist", option)
        names = set(replaces)
        for item in self._inputs:
            if item.real.parent == target and item.real.name in names and not force:
                raise OutputError(path, f"holds {item.path} ({item.what}), which the new folder replaces; "
                                  "give --force to replace it", option)
        self._claimed_folders[target] = option
        return target

    # ---- after the work: the contents ---------------------------------------------------------

    def _target(self, path: str | PathLike[str], folder: bool = False) -> Path:
        target = _resolve(path)
        option = (self._claimed_folders if folder else self._claimed_files).get(target)
        if target in self._files or target in self._folders:
            raise OutputError(target, "named twice among the outputs of one command", option)
        for other in self._folders:
            if other in target.parents or target in other.parents:
                raise OutputError(target, f"overlaps the output folder {other}", option)
        if not folder:
            self._check_file(target, option, target, need_folder=False)
        elif self._input_at(target) is not None:
            raise OutputError(target, "is an input of its command, not a folder", option)
        return target

    def add_bytes(self, path: str | PathLike[str], data: bytes) -> None:
        """Collect a file's whole content (a symbolic link: its target's)."""
        self._files[self._target(path)] = bytes(data)

    def add_text(self, path: str | PathLike[str], text: str) -> None:
        """Collect a text file (UTF-8, newlines as given)."""
        self.add_bytes(path, text.encode("utf-8"))

    def add_folder(
        self,
        path: str | PathLike[str],
        files: Mapping[str, bytes | str],
        *,
        keep_others: bool = False,
        drop: Collection[str] = (),
    ) -> None:
        """Collect a whole folder, written beside it and swapped in as one.

        Args:
            path: The folder; created if missing, replaced whole if present.
            files: ``file name -> content`` (text is written as UTF-8); names only, no folders.
            keep_others: Carry over the entries of an existing folder that ``files`` does not
                name (hard links, or copies across file systems).
            drop: Names of an existing folder's entries never carried over (an old campaign's
                files that the new one does not have).
        """
        # a symbolic link to a folder: swap the folder it names, keep the link
        target = self._target(path, folder=True)
        for other in self._files:
            if target in other.parents:
                raise OutputError(other, f"lies inside the output folder {target}")
        content = {}
        for name, data in files.items():
            if not name or Path(name).name != name or name in (".", ".."):
                raise OutputError(target / name, "a folder's outputs must be plain file names")
            content[name] = data.encode("utf-8") if isinstance(data, str) else bytes(data)
        self._folders[target] = _Folder(content, keep_others, frozenset(drop))

    def discard(self) -> None:
        """Forget every content collected; nothing is written (the inputs and claims stay)."""
        self._files.clear()
        self._folders.clear()

    def commit(self) -> None:
        """Write every output, all or none.

        Raises:
            OutputError: An output cannot be written; every target was left as it was and no
                temporary file remains.
        """
        with _signals_held() if self._hold_signals else contextlib.nullcontext():
            self._commit()
        self.committed = True
        self.discard()

    def _commit(self) -> None:
        staged: list[tuple[Path, Path]] = []        # (temporary, target) of files
        folders: list[tuple[Path, Path]] = []       # (temporary folder, target)
        parents = {t.parent for t in self._files} | {t.parent for t in self._folders}
        for parent in parents:
            remove_stale_temporaries(parent)
        current: Path | None = None
        try:
            for target, data in self._files.items():
                current = target
                if target.is_dir():
                    raise IsADirectoryError(errno.EISDIR, "is a folder", str(target))
                if target.exists() and not target.is_file():
                    raise OSError(errno.EINVAL, "is not a regular file", str(target))
                staged.append((_write_file(target.parent, _temporary_name(target), data,
                                           _new_mode(target, 0o666)), target))
            for target, folder in self._folders.items():
                current = target
                folders.append((self._stage_folder(target, folder), target))
        except OSError as err:
            self._remove(staged, folders)
            reason = err.strerror or str(err)
            option = self._claimed_files.get(current) or self._claimed_folders.get(current) if current else None
            if option is not None:
                reason = f"cannot be written: {reason}"
            raise OutputError(current or "output", reason, option) from err
        except BaseException:
            self._remove(staged, folders)
            raise
        self._rename_all(staged, folders)

    def _stage_folder(self, target: Path, folder: _Folder) -> Path:
        if target.exists() and not target.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, "is a file, not a folder", str(target))
        temporary = Path(tempfile.mkdtemp(dir=target.parent, prefix=_temporary_name(target),
                                          suffix=TEMPORARY_SUFFIX))
        try:
            for name, data in folder.files.items():
                fd = os.open(temporary / name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
                try:
                    _write_all(fd, data)
                    os.fsync(fd)
                    os.fchmod(fd, _new_mode(target / name, 0o666))
                finally:
                    os.close(fd)
            if folder.keep_others and target.is_dir():
                for entry in os.scandir(target):
                    if entry.name in folder.files or entry.name in folder.drop or _STALE.match(entry.name):
                        continue
                    _carry_over(Path(entry.path), temporary / entry.name)
            os.chmod(temporary, _new_mode(target, 0o777))
        except BaseException:
            shutil.rmtree(temporary, ignore_errors=True)
            raise
        return temporary

    @staticmethod
    def _remove(staged: list[tuple[Path, Path]], folders: list[tuple[Path, Path]]) -> None:
        for temporary, _ in staged:
            with contextlib.suppress(OSError):
                os.unlink(temporary)
        for temporary, _ in folders:
            shutil.rmtree(temporary, ignore_errors=True)

    def _rename_all(self, staged: list[tuple[Path, Path]], folders: list[tuple[Path, Path]]) -> None:
        backups: list[tuple[Path, Path | None]] = []     # (target, its old content or None)
        swapped: list[tuple[Path, Path, bool]] = []      # (target, temporary, existed before)
        target = staged[0][1] if staged else (folders[0][1] if folders else Path("output"))
        try:
            for temporary, target in staged:
                backup = None
                if target.exists():
                    backup = target.with_name(_temporary_name(target) + "old" + TEMPORARY_SUFFIX)
                    os.link(target, backup)
                backups.append((target, backup))
                os.replace(temporary, target)
            for temporary, target in folders:
                existed = target.exists()
                if existed:
                    if not _exchange(temporary, target):
                        aside = temporary.with_name(temporary.name + ".old" + TEMPORARY_SUFFIX)
                        os.rename(target, aside)
                        os.rename(temporary, target)
                        os.rename(aside, temporary)
                else:
                    os.rename(temporary, target)
                swapped.append((target, temporary, existed))
        except OSError as err:
            self._roll_back(backups, swapped, staged, folders)
            raise OutputError(target, err.strerror or str(err)) from err
        for _, backup in backups:
            if backup is not None:
                with contextlib.suppress(OSError):
                    os.unlink(backup)
        for _, temporary, existed in swapped:
            if existed:
                shutil.rmtree(temporary, ignore_errors=True)

    @staticmethod
    def _roll_back(backups, swapped, staged, folders) -> None:
        for target, temporary, existed in reversed(swapped):
            with contextlib.suppress(OSError):
                if existed:
                    _exchange(temporary, target)
                else:
                    os.rename(target, temporary)
        for target, backup in reversed(backups):
            with contextlib.suppress(OSError):
                if backup is None:
                    os.unlink(target)
                else:
                    os.replace(backup, target)
            if backup is not None:
                # a target never replaced is the backup's own inode: rename then does nothing
                with contextlib.suppress(OSError):
                    os.unlink(backup)
        OutputSet._remove(staged, folders)


def _carry_over(source: Path, destination: Path) -> None:
    if source.is_dir() and not source.is_symlink():
        shutil.copytree(source, destination, symlinks=True, copy_function=_link_or_copy)
    elif source.is_symlink():
        os.symlink(os.readlink(source), destination)
    else:
        _link_or_copy(source, destination)


def _link_or_copy(source: str | Path, destination: str | Path) -> None:
    try:
        os.link(source, destination)
    except OSError:
        shutil.copy2(source, destination)
