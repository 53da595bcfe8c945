"""The experiments, grouped by the question each answers:

- :mod:`.engines`: do the engines agree with the model and with each other (check, conformance,
  speed, accuracy)?
- :mod:`.training`: train, evaluate, sweep, bench, status.
- :mod:`.comparison`: does a policy carry over between engines (transfer, robustness, curves,
  gait)?
- :mod:`.publishing`: report, pack, video.
"""
