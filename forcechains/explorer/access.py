"""Which files the explorer page may open: those under one data root, plus the files the server chose.

The page's file box is typed by whoever reaches the server (anyone on the network with
`forcechains app --address 0.0.0.0`), so a typed path is resolved (`..`, symlinks) and refused
unless it lies inside the root, with one message whether or not it exists: outside the root the
page says nothing about the server's file system. The file given on the command line and the
default ensemble are chosen by whoever started the server, so they open wherever they are.
No Panel import.
"""
from __future__ import annotations

import os

from ..errors import InvalidInputError


class DataRoot:
    """The directory whose files (at any depth, after resolving symlinks) the page may open."""

    def __init__(self, root, allowed=()):
        root = os.path.realpath(os.fspath(root))
        if not os.path.isdir(root):
            raise InvalidInputError(f"--data-dir: expected an existing directory, got {root!r}")
        self.root = root
        self.allowed = {os.path.realpath(os.fspath(p)) for p in allowed if p}

    @classmethod
    def for_file(cls, path=None, data_dir=None, allowed=()):
        """The root of a server started on `path`: `data_dir`, else the file's directory, else the cwd."""
        if data_dir is None:
            data_dir = os.path.dirname(os.path.abspath(path)) if path else os.getcwd()
        return cls(data_dir, allowed=(path, *allowed))

    def resolve(self, path) -> str:
        """The real path of `path` (relative paths are taken from the root) if the page may open it.

        Raises InvalidInputError with the same message for every path outside the root, existing or not.
        """
        text = os.fspath(path)
        real = os.path.realpath(os.path.join(self.root, text) if text else self.root)
        if real in self.allowed or os.path.commonpath([self.root, real]) == self.root:
            return real
        raise InvalidInputError(f"input: expected a file inside the data directory {self.root}, got {text!r}")
