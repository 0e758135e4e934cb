"""Benchmark suites, run by ``imle bench SUITE [--quick] [--device DEVICE]``.

Each module is a suite with a ``main()`` and its own flags; results go to
``results/bench/`` as a markdown table and a JSON file (docs/benchmarks.md has the
figures and the commands that measured them).
"""

#: Modules here that are shared by suites rather than suites themselves.
HELPERS = frozenset({"common", "paper_table", "toy"})
