"""The files neuroevo reads and writes for the user: regular files only, read with a size bound,
written atomically.

A path the user names may be anything: a FIFO (opening it for reading waits for a writer
forever), a device (``/dev/zero`` reads without end), a directory or a huge file. Every read
goes through `open_regular`, which opens without blocking, checks that the path is a regular
file of at most ``limit`` bytes and refuses anything else with a `FileRefused` whose message
completes the sentence "the recipe PATH ..." (the caller names the file's role).
"""
import os
import stat

import torch


class FileRefused(ValueError):
    """A path that is not a regular, readable file of a reasonable size."""


def size_text(count):
    """A byte count as people read it: 512 bytes, 1.5 MiB, 37.3 GiB."""
    if count < 1024:
        return f"{count} bytes"
    for unit in ("KiB", "MiB", "GiB"):
        count /= 1024
        if count < 1024 or unit == "GiB":
            return f"{count:.1f} {unit}"


def open_regular(path, limit):
    """``path`` opened for reading in binary mode, once it is known to be a regular file of at
    most ``limit`` bytes; `FileRefused` otherwise (a missing file raises FileNotFoundError)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO opens at once, unread
    except FileNotFoundError:
        raise
    except OSError as error:
        raise FileRefused(f"cannot be read ({error.strerror or error})") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file (a device, FIFO or socket)"
        raise FileRefused(f"is {kind}")
    if info.st_size > limit:
        os.close(fd)
        raise FileRefused(f"is {size_text(info.st_size)}, more than the {size_text(limit)} such a file can be")
    os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


def read_text(path, limit):
    """The UTF-8 text of the regular file ``path`` (`open_regular`); UnicodeDecodeError as
    ``bytes.decode`` raises it."""
    with open_regular(path, limit) as file:
        return file.read(limit + 1).decode("utf-8")


def save(payload, path):
    """Write ``payload`` (a ``str`` as UTF-8 text, else by ``torch.save``) to ``path``
    atomically: a kill mid-write leaves the previous file, and a reader (another rank resuming
    the run) sees the previous file or the new one, never a part of it."""
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(payload, str):
        tmp.write_text(payload, encoding="utf-8")
    else:
        torch.save(payload, tmp)
    os.replace(tmp, path)
