"""`panel serve apps/explorer.py [--args FILE]`: the explorer through Panel's own server.

Only an entry point: the app is `forcechains.explorer` (installed with the package), which
`forcechains app [FILE]` serves too.
"""
import panel as pn

from forcechains.explorer.app import serve_session

if pn.state.served:  # runs once per browser session
    serve_session()
