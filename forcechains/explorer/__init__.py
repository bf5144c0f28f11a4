"""The forcechains explorer: a Panel app over an ensemble HDF5 file.

Layers, one way: `ensemble` (reads the file into library records, caches per-sample work),
`colours` (cluster labels -> colour index per bond), `state` (a `param` model of what is
selected, no Panel import), `views` (Bokeh figures and the column data they show, built from
records), `app` (Panel layout and wiring; the only Panel user). Serve with
`forcechains app [FILE]` or `panel serve apps/explorer.py --args FILE`.
"""
