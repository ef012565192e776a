"""File handling shared by the readers and the writer."""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from contextlib import contextmanager
from typing import BinaryIO, Callable, Iterator


@contextmanager
def atomic_path(path) -> Iterator[Path]:
    """A temporary path beside `path` to write to; moved over `path` in one step when the block succeeds.

    Readers of `path` see the old file or the complete new one, never a partial write; on any error the
    temporary file is removed and `path` is untouched. An OSError (a missing folder, a full disk) names `path`,
    not the temporary file.
    """
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    try:
        yield temporary
        os.replace(temporary, path)
    except BaseException as error:
        temporary.unlink(missing_ok=True)
        if isinstance(error, OSError) and error.errno is not None:
            raise type(error)(error.errno, error.strerror, os.fspath(path)) from error
        raise


def write_atomically(path, write: Callable[[BinaryIO], None]) -> None:
    """Run `write` on a new temporary file beside `path`, then move it over `path` (see atomic_path)."""
    with atomic_path(path) as temporary:
        # "x" creates the file with the user's default permissions (unlike mkstemp's 0600).
        with open(temporary, "xb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())


def read_head(path, size: int) -> bytes:
    """The first `size` bytes of the file (fewer if it is shorter)."""
    with open(path, "rb") as stream:
        return stream.read(size)
