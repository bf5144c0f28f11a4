"""The explorer page opens files only under its data root (forcechains.explorer.access)."""
from __future__ import annotations

import os

import pytest

from forcechains.errors import InvalidInputError
from forcechains.explorer.access import DataRoot


@pytest.fixture
def tree(tmp_path):
    """root/ with a file, a subdirectory and symlinks; outside/ next to it with a file."""
    root, outside = tmp_path / "root", tmp_path / "outside"
    (root / "sub").mkdir(parents=True)
    outside.mkdir()
    (root / "sub" / "in.h5").write_bytes(b"x")
    (outside / "secret.h5").write_bytes(b"x")
    os.symlink(outside / "secret.h5", root / "out_link.h5")
    os.symlink(outside, root / "out_dir")
    os.symlink(root / "sub" / "in.h5", root / "in_link.h5")
    return root, outside


def _refusal(root, path):
    with pytest.raises(InvalidInputError) as info:
        root.resolve(path)
    return str(info.value)


def test_inside_paths_resolve(tree):
    root, _ = tree
    r = DataRoot(root)
    want = str((root / "sub" / "in.h5").resolve())
    assert r.resolve(root / "sub" / "in.h5") == want
    assert r.resolve("sub/in.h5") == want  # relative to the root
    assert r.resolve(root / "sub" / ".." / "sub" / "in.h5") == want
    assert r.resolve(root / "in_link.h5") == want  # symlink inside -> inside
    assert r.resolve(root / "missing.h5") == str(root.resolve() / "missing.h5")  # inside: the usual messages follow


def test_outside_paths_are_refused(tree):
    root, outside = tree
    r = DataRoot(root)
    for path in (outside / "secret.h5", "/etc/passwd", root / ".." / "outside" / "secret.h5", "../outside/secret.h5",
                 root / "out_link.h5", root / "out_dir" / "secret.h5", str(root) + "_sibling/x.h5"):
        msg = _refusal(r, path)
        assert msg.startswith("input: expected a file inside the data directory"), msg
        assert "\n" not in msg


def test_refusal_says_nothing_about_existence(tree):
    root, outside = tree
    r = DataRoot(root)
    existing, missing = str(outside / "secret.h5"), str(outside / "nothing.h5")
    assert _refusal(r, existing).replace(existing, "P") == _refusal(r, missing).replace(missing, "P")
    assert _refusal(r, str(outside)).replace(str(outside), "P") == _refusal(r, missing).replace(missing, "P")


def test_allowed_files_and_defaults(tree, monkeypatch):
    root, outside = tree
    secret = outside / "secret.h5"
    r = DataRoot.for_file(secret)  # FILE's directory is the root, FILE itself opens
    assert r.root == str(outside.resolve()) and r.resolve(secret) == str(secret.resolve())
    r = DataRoot.for_file(root / "sub" / "in.h5", data_dir=root / "sub", allowed=(secret,))
    assert r.resolve(secret) == str(secret.resolve())  # an allowed file outside the root
    assert _refusal(r, outside / "nothing.h5")
    monkeypatch.chdir(root)
    assert DataRoot.for_file(None).root == str(root.resolve())  # no FILE: the current directory
    with pytest.raises(InvalidInputError, match="--data-dir: expected an existing directory"):
        DataRoot(root / "sub" / "in.h5")


def test_state_refuses_outside_and_opens_default(tree, tmp_path):
    from forcechains.data import default_ensemble
    from forcechains.explorer.app import data_root
    from forcechains.explorer.state import ExplorerState

    root, outside = tree
    s = ExplorerState(root=data_root(None, root))
    assert s.load(outside / "secret.h5") is False
    assert s.message.startswith("input: expected a file inside the data directory")
    assert s.load(root / "missing.h5") is False and "expected an existing file" in s.message  # inside: as before
    assert s.load(default_ensemble()) is True and s.ensemble is not None  # the shipped ensemble opens anywhere
