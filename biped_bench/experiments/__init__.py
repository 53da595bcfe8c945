"""The experiments, grouped by the question each answers:

- :mod:`.engines`: do the engines agree with the model and with each other (check, conformance,
  speed, accuracy)?
- :mod:`.training`: train, evaluate, sweep, bench, status.
- :mod:`.comparison`: does a policy carry over between engines (transfer, robustness, curves,
  gait)?
- :mod:`.publishing`: report, pack, video.

Each experiment has ``run(...) -> Result`` (:mod:`.result`: the rows, the files written, a
summary) for a notebook; a command under :mod:`biped_bench.cli` parses its options, calls it and
prints the table built beside it.
"""
