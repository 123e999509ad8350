"""The launcher behind ``launch.py`` (and the ``hmpcc`` command): the wiring that needs both the
world and the robots.

`cli` parses every subcommand and calls the typed functions of `distributed` (``run``),
`inprocess` (``run --inprocess``), `tools` (``add``, ``kill``, ``stop``, ``list``, ``echo``,
``hz``, ``keys``, ``router``), `experiments` (``experiment``) and `plots` (``plot``); `summary`
prints a run's summary for a person, `children` builds the command lines of the processes they
start, `endpoints` holds the parsed Zenoh flags.
"""
