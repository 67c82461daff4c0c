"""The lab: what produces the published results, kept outside the installed toolkit.

It runs from a checkout (``python -m lab results --out docs/results``) and is not installed with
``pip install .`` (pyproject.toml packages ``mpc`` and ``dp`` only).  It imports the toolkit; the
toolkit never imports it (tests/test_architecture.py).

- :mod:`lab.results`: the framework (parts, the page, its stamp, the snippets);
- :mod:`lab.parts`: one module per section of the results page, in page order;
- :mod:`lab.studies`: the studies the parts run (step time against horizon, the GPI solve benchmark, the
  shield's paired runs and calibration, the Monte Carlo helpers);
- :mod:`lab.references`: two hand-written controllers used only as timing references (a plain RTI, a plain
  fatrop OCP);
- :mod:`lab.benchmarks`: command-line benchmarks (``python -m lab.benchmarks.NAME --help``);
- ``lab/data/``: figures the lab compares with (the course report's tables).
"""
