"""The launcher behind ``launch.py``: the wiring that needs both the world and the robots.

`cli` parses every subcommand and calls the typed functions of `distributed` (``run``),
`inprocess` (``run --inprocess``), `tools` (``add``, ``kill``, ``list``, ``echo``, ``hz``,
``router``), `experiments` (``experiment``) and `plots` (``plot``); `children` builds the
command lines of the processes they start, `endpoints` holds the parsed Zenoh flags.
"""
