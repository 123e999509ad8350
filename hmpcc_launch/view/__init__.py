"""Seeing a run: a live view in the browser, replay of run folders, MCAP recordings, stills.

`launch.py view` serves a page (plain HTML, JavaScript and a 2-D canvas, every asset in
``static/``) from a stdlib HTTP server on 127.0.0.1; its data comes from a live run (a Zenoh
client, `live`) or from a finished run folder (`replay`), both turned into the same JSON frames
by `scene`.  `mcap_io` writes MCAP files with Foxglove's schemas (from a run folder, or from a
live run with `launch.py record`); `stills` renders a GIF or MP4 of a run folder.

The viewer is the optional extra ``view`` (docs/design.md §8): the page needs nothing beyond the
core install, MCAP needs ``mcap``, the stills need matplotlib (and imageio-ffmpeg for MP4).
"""
