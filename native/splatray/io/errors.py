"""The one error every reader and writer raises for a file it cannot read or write."""

from __future__ import annotations

import os


class SplatFileError(ValueError):
    """A splat file that cannot be read (or written): `path` names the file, `detail` the element or field and
    the problem, as "element 'vertex': property 'x' is missing"."""

    def __init__(self, path, detail: str):
        self.path = os.fspath(path)
        self.detail = detail
        super().__init__(f"{self.path}: {detail}")

    def __reduce__(self):
        return type(self), (self.path, self.detail)
