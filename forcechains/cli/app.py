"""`forcechains app [FILE]`: serve the Panel explorer (forcechains.explorer) on localhost.

With no FILE the default ensemble shipped with the package is opened (if it is missing, one is
built once into the user cache directory, with a progress bar, and reused). A FILE that cannot
be read is reported here on the terminal and in the page, and the server keeps serving: another
file can be opened from the page, but only one under the data directory (--data-dir; by default
FILE's directory, else the current directory), so that whoever reaches the server cannot probe
or open other files of its machine. FILE and the default ensemble open wherever they are.
"""
from __future__ import annotations

import os
import socket
import sys

from .. import _check
from ..errors import ForceChainsError


def register(sub):
    p = sub.add_parser("app", help="serve the interactive explorer (Panel) on localhost", description=__doc__)
    p.add_argument("file", nargs="?", default=None, help="ensemble HDF5 file (default: the embedded ensemble)")
    p.add_argument("--data-dir", default=None, metavar="DIR",
                   help="the page opens only files under DIR, after resolving .. and symlinks "
                        "(default: FILE's directory, else the current directory)")
    p.add_argument("--port", type=int, default=5006, help="TCP port, 0 = any free port (default 5006)")
    p.add_argument("--address", default="127.0.0.1", help="interface to bind (default 127.0.0.1, localhost only)")
    p.add_argument("--no-show", action="store_true", help="do not open a browser tab")
    p.add_argument("--backend", default="canvas", choices=("canvas", "webgl"),
                   help="Bokeh output backend (webgl is faster with a real GPU)")
    p.add_argument("--check", action="store_true",
                   help="build the app once without serving, print what it shows and exit (0 if the file loaded)")
    p.set_defaults(run=run)


def _free_port(address):
    with socket.socket() as s:
        s.bind((address, 0))
        return s.getsockname()[1]


def run(args):
    port = _check.integer("--port", args.port, minimum=0, maximum=65535)
    path = args.file
    from ..explorer import app as explorer
    from ..explorer.ensemble import load

    root = explorer.data_root(path, args.data_dir)  # before the default ensemble fills in: no FILE, root = cwd
    if path is None:
        from ..data import default_ensemble

        path = default_ensemble(progress=True)
    else:
        path = os.path.abspath(path)
    root.allowed.add(os.path.realpath(path))

    if args.check:
        return _check_app(explorer, path, args.backend)
    try:  # report a bad file on the terminal now; the page shows it too and the server stays up
        load(path)
    except ForceChainsError as exc:
        print(f"forcechains app: error: {exc} (serving anyway: open another file in the page)", file=sys.stderr)
    import panel as pn

    if port == 0:
        port = _free_port(args.address)
    origins = [f"{args.address}:{port}", f"localhost:{port}", f"127.0.0.1:{port}"]
    print(f"forcechains app: serving {path} at http://{args.address}:{port}/explorer (the page opens files under "
          f"{root.root})", file=sys.stderr, flush=True)

    def session():
        return explorer.create_app(path, backend=args.backend, root=root)

    pn.serve({"explorer": session}, port=port, address=args.address, websocket_origin=origins,
             show=not args.no_show, title="forcechains explorer", liveness=True)
    return 0


def _check_app(explorer, path, backend):
    """Build one session's views (no server) and print a summary: a smoke test for scripts and CI."""
    app = explorer.Explorer(path, backend=backend)
    s = app.state
    if s.message:
        return 2  # the message is already on stderr
    print(f"forcechains app --check: {path}")
    print(f"  sets: {', '.join(s.ensemble.set_names)}")
    if s.has_packing:
        net = s.network()
        _, summary, kept = s.clusters_at()
        print(f"  packing {s.set_name}/{s.sample}: {net.n_nodes} grains, {net.n_contacts} bonds; at f = {s.threshold:.2f} <F>: "
              f"{summary['n_clusters']} clusters, largest {summary['s_max']} bonds, m2 = {summary['m2']:.4g}")
    if s.table() is not None:
        quality, why = s.quality()
        table, fam = s.table(), s.family()
        print(f"  collapse of {s.set_name}: {fam.describe(len(table.sizes))}, N = "
              f"{', '.join(f'{n:.0f}' for n in table.sizes[fam.index])}; "
              f"S = {quality:.4g} at phi = {s.phi:.3f}, nu = {s.nu:.3f}, f_c = {s.f_c:.3f}")
    else:
        print(f"  {s.ensemble.no_sweeps_message}")
    return 0
