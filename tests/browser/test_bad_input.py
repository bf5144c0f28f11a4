"""Bad files: a readable message in the page and on the terminal, and the server keeps serving."""
from __future__ import annotations

import sys

import h5py
import pytest
from playwright.sync_api import expect

from conftest import Server, free_port, goto_app, js_errors

expect.set_options(timeout=60_000)


@pytest.fixture(scope="module")
def bad_files(ensemble_file, tmp_path_factory):
    from forcechains.io import open_store, read_packings, write_packing

    d = tmp_path_factory.mktemp("bad")
    foreign = d / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.attrs["schema"] = "hoomd"
        f["x"] = [1.0, 2.0]
    corrupt = d / "corrupt.h5"
    corrupt.write_bytes(ensemble_file.read_bytes()[:4096])  # a truncated copy: HDF5 header, no data
    garbage = d / "garbage.h5"
    garbage.write_bytes(b"this is not an HDF5 file\n" * 40)
    no_sweeps = d / "no_sweeps.h5"
    with open_store(ensemble_file) as src, open_store(no_sweeps, "a") as dst:
        for name, index, packing in read_packings(src):
            write_packing(dst, name, index, packing)
            break
    return {"missing": d / "does_not_exist.h5", "foreign": foreign, "corrupt": corrupt, "garbage": garbage,
            "no_sweeps": no_sweeps}


@pytest.fixture(scope="module")
def cli_server(bad_files, tmp_path_factory):
    """`forcechains app MISSING --no-show` through the real CLI; the data root holds every test file."""
    port = free_port()
    server = Server([sys.executable, "-m", "forcechains", "app", str(bad_files["missing"]), "--no-show",
                     "--port", str(port), "--data-dir", str(tmp_path_factory.getbasetemp())], port, "explorer")
    yield server
    server.stop()


def _open(page, path):
    page.locator(".file-input input").fill(str(path))
    page.get_by_role("button", name="Open").click()


def test_bad_files_keep_serving(page, cli_server, bad_files, ensemble_file, console):
    goto_app(page, cli_server.url)
    alert = page.locator(".fc-error")
    expect(alert).to_contain_text("expected an existing file")
    expect(alert).to_contain_text("does_not_exist.h5")
    for key, words in (("foreign", "expected a forcechains HDF5 file, got schema 'hoomd'"),
                       ("garbage", "expected a forcechains HDF5 file"),
                       ("corrupt", str(bad_files["corrupt"]))):
        _open(page, bad_files[key])
        expect(alert).to_contain_text(words)
        assert cli_server.alive()
    _open(page, bad_files["no_sweeps"])
    expect(alert).to_be_hidden()
    expect(page.locator(".n-clusters")).to_be_visible()  # the packing view still works
    page.get_by_text("Collapse", exact=True).click()
    expect(page.locator(".collapse-note")).to_contain_text("no m2 tables (sweeps) in this file")
    _open(page, ensemble_file)
    page.get_by_text("Collapse", exact=True).click()
    expect(page.locator(".s-value")).to_contain_text("S = ")
    out = cli_server.output
    assert "does_not_exist.h5" in out and "hoomd" in out and "corrupt.h5" in out, out
    assert "Traceback" not in out, out
    assert cli_server.alive()
    assert not js_errors(console), console


def test_paths_outside_the_data_root_are_refused(page, cli_server, ensemble_file, tmp_path_factory, console):
    """Outside --data-dir (directly, by `..` or through a symlink) the page gets one message, existing or not."""
    base = tmp_path_factory.getbasetemp()
    links = tmp_path_factory.mktemp("links")
    (links / "passwd.h5").symlink_to("/etc/passwd")
    (links / "nowhere.h5").symlink_to("/nonexistent/nowhere.h5")
    goto_app(page, cli_server.url)
    alert = page.locator(".fc-error")
    seen = set()
    for path in ("/etc/passwd", "/nonexistent/nowhere.h5", "/".join([str(base), *[".."] * len(base.parts), "etc/passwd"]), links / "passwd.h5",
                 links / "nowhere.h5"):
        _open(page, path)
        expect(alert).to_contain_text(f"expected a file inside the data directory {base.resolve()}, got '{path}'")
        seen.add(alert.inner_text().replace(str(path), "P"))
        assert cli_server.alive()
    assert len(seen) == 1, seen  # the same words whether the path exists, is a file, or not
    _open(page, ensemble_file)  # inside the root: opens
    expect(alert).to_be_hidden()
    expect(page.locator(".n-clusters")).to_be_visible()
    assert "Traceback" not in cli_server.output
    assert not js_errors(console), console
