"""Run and study folders: what they may hold, the checks before any work, and the lock.

A run folder holds only the files a run writes (``RUN_PARTS``); a study folder holds its
``seed-N`` run folders and ``STUDY_PARTS``. A new run or study may start in a folder that does
not exist, is empty, or holds an unfinished start of the same recipe (its recipe.toml and logs,
no checkpoint); any other folder is refused with one line, because starting there would
overwrite what it holds. ``force`` starts there anyway: the run's own files (``RUN_PARTS``) are
replaced, every other file is left as it is.

Before a run or resume does any work, each part the folder already holds must be of its kind
(a file or a folder, never a symbolic link) and the folder and its subfolders writable, so that
no write fails after the work is done. For the run's life the folder is locked (`FolderLock`):
a second run or resume into it is refused, naming the process that holds it.
"""
import fcntl
import json
import os
import re
import shutil
import tempfile
import tomllib
from pathlib import Path

from neuroevo.checkpoint import changed_keys
from neuroevo.files import FileRefused, read_text
from neuroevo.recipe import InputError

# name -> whether it is a folder; every file may also be left as NAME.tmp by a kill mid-write
RUN_PARTS = {"recipe.toml": False, "checkpoint.pt": False, "best.pt": False, "summary.json": False,
             "compile.log": False, "figures": True, "tensorboard": True}
# what a new start with force removes: the previous run's state and logs, which would mix with
# the new run's (recipe.toml, figures and compile.log are overwritten by name)
FORCE_REMOVES = ("checkpoint.pt", "best.pt", "summary.json", "tensorboard")
STUDY_PARTS = {"study.json": False, "study.md": False, "compile.log": False}
SEED_FOLDER = re.compile(r"seed-\d+")
MAX_JSON_BYTES = 64 * 2**20


class FolderError(InputError):
    """A folder that a run or study must not use, with the remedy in the message."""


def _listed(names, limit=3):
    names = sorted(names)
    return ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _is_part(name, parts):
    return name in parts or (name.endswith(".tmp") and name[:-4] in parts and not parts[name[:-4]])


def check_parts(folder, parts):
    """Refuse a folder whose parts are symbolic links or of the wrong kind, or that cannot be
    written in (a probe file in it and in each subfolder part, removed at once)."""
    for name, is_folder in parts.items():
        path = folder / name
        if path.is_symlink():
            raise FolderError(f"{path} is a symbolic link; a run folder's files must be its own "
                              f"(remove the link, or use another --out)")
        if path.exists() and path.is_dir() != is_folder:
            kind = "a folder" if is_folder else "a file"
            raise FolderError(f"{path} must be {kind}; remove it, or use another --out")
    for path in [folder] + [folder / name for name, is_folder in parts.items() if is_folder]:
        if path.is_dir():
            try:
                tempfile.TemporaryFile(dir=path).close()
            except OSError as error:
                raise FolderError(f"cannot write in {path} ({error.strerror or error}); "
                                  "make it writable, or use another --out") from None


def _recipe_differs(folder, recipe):
    """The keys in which the folder's recipe.toml differs from ``recipe`` (a resolved recipe);
    ``["recipe.toml"]`` when it cannot be read as one."""
    try:
        written = tomllib.loads(read_text(folder / "recipe.toml", 2**20))
    except (OSError, FileRefused, UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError):
        return ["recipe.toml"]
    if not all(isinstance(table, dict) for table in written.values()):
        return ["recipe.toml"]
    return changed_keys(written, recipe)


def _names(folder):
    """The names of the entries of ``folder``, None if it does not exist; `FolderError` if it
    is not a folder."""
    if not folder.exists():
        return None
    if not folder.is_dir():
        raise FolderError(f"{folder} is a file, not a folder; give a folder's path")
    return {path.name for path in folder.iterdir()}


def check_new_run(folder, recipe, force=False):
    """Refuse to start a run of the resolved ``recipe`` in ``folder`` where that would overwrite
    what the folder holds (see the module docstring), unless ``force``; either way, refuse
    parts of the wrong kind (`check_parts`). Nothing is created or removed here."""
    folder = Path(folder)
    names = _names(folder)
    if names is None:
        return
    if names and not force:
        foreign = [name for name in names if not _is_part(name, RUN_PARTS)]
        if "checkpoint.pt" in names:
            raise FolderError(f"{folder} already holds a run: pass --resume {folder} to continue it, "
                              "--force to start it again, or another --out")
        if foreign:
            raise FolderError(f"{folder} holds files that are not a run's ({_listed(foreign)}); "
                              "use another --out, or --force to run there anyway")
        differs = _recipe_differs(folder, recipe) if "recipe.toml" in names else []
        if differs:
            raise FolderError(f"{folder} holds the start of a run of another recipe "
                              f"({_listed(differs)} differs); use another --out, or --force to "
                              "start this one there")
    check_parts(folder, RUN_PARTS)


def clear_previous_run(folder):
    """Remove the previous run's state and logs (``FORCE_REMOVES``) from ``folder``, for a
    new run started there with ``force`` (under the folder's lock)."""
    for name in FORCE_REMOVES:
        path = Path(folder) / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def read_study(folder):
    """The folder's study.json as a dict, or None if it has none; `FolderError` if it is
    not one neuroevo wrote."""
    path = Path(folder) / "study.json"
    if not path.exists():
        return None
    try:
        study = json.loads(read_text(path, MAX_JSON_BYTES))
    except (OSError, FileRefused, UnicodeDecodeError, ValueError, RecursionError):
        study = None
    recipe = study.get("recipe", {}) if isinstance(study, dict) else None
    if not isinstance(study, dict) or not {"seeds", "table", "runs"} <= study.keys() \
            or not isinstance(recipe, dict) or not all(isinstance(t, dict) for t in recipe.values()):
        raise FolderError(f"{path} is not a neuroevo study's table; use another --out, "
                          "or --force to write the study there anyway")
    return study


def check_new_study(folder, recipe, force=False):
    """Refuse to run a study of the resolved ``recipe`` in ``folder`` where it would overwrite
    what the folder holds: files that are not a study's, or the study.json of another recipe
    (a study's budget may grow: ``checkpoint.RESUMABLE``). Its seed folders are checked when
    their runs start or resume."""
    folder = Path(folder)
    names = _names(folder)
    if names is None:
        return
    if not force:
        foreign = [name for name in names if not (_is_part(name, STUDY_PARTS) or SEED_FOLDER.fullmatch(name))]
        if foreign:
            raise FolderError(f"{folder} holds files that are not a seed study's ({_listed(foreign)}); "
                              "use another --out, or --force to run the study there anyway")
        study = read_study(folder)
        if study is None and "study.md" in names:
            raise FolderError(f"{folder} holds a study.md without its study.json; use another "
                              "--out, or --force to write the study there anyway")
        differs = changed_keys(study["recipe"], recipe) if study is not None and "recipe" in study else []
        if differs:
            raise FolderError(f"{folder} holds a study of another recipe ({_listed(differs)} "
                              "differs); use another --out, or --force to write this study there")
    check_parts(folder, STUDY_PARTS)


def _lock_holder(fd):
    """The id of the process holding an flock on the file of ``fd``, from /proc/locks (Linux);
    None where that cannot be read."""
    info = os.fstat(fd)
    inode = f"{os.major(info.st_dev):02x}:{os.minor(info.st_dev):02x}:{info.st_ino}"
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    for fields in (line.split() for line in lines):
        if len(fields) > 5 and fields[1] == "FLOCK" and fields[5] == inode:
            return fields[4]
    return None


class FolderLock:
    """An exclusive lock on a folder for a run's or study's life: ``flock`` on the folder
    itself, so nothing is written into it. The kernel drops the lock when the process ends,
    however it ends, so a killed run never leaves its folder locked."""

    def __init__(self, folder):
        self.fd = None
        try:
            fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        except OSError as error:
            raise FolderError(f"cannot open {folder} ({error.strerror or error}); "
                              "give a folder's path, or use another --out") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _lock_holder(fd)
            os.close(fd)
            who = f"process {holder}" if holder else "another process"
            raise FolderError(f"{folder} is in use by {who} (a run, resume or study in it); "
                              "wait for it to end, or use another --out") from None
        self.fd = fd

    def release(self):
        """Give the folder up."""
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor drops the flock
            self.fd = None

    def __del__(self):
        self.release()
