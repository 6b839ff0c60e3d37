"""The runner tools: what executes, sweeps, times and checks the studies.

* :mod:`drift.tools.notebooks`: execute the paper notebooks (``python -m drift notebooks``).
* :mod:`drift.tools.sweep`: one notebook over a parameter grid (``python -m drift sweep``).
* :mod:`drift.tools.bench`: the benchmark harness (``python -m drift bench``);
  :mod:`drift.tools.car_bench`: its car cases.
* :mod:`drift.tools.results_cli`: check, verify and re-make the stored results
  (``python -m drift results``).

Tools may import anything; nothing but :mod:`drift.__main__` imports a tool
(``tests/test_layout.py``).
"""
