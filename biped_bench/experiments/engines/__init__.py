"""Do the engines agree: with the model (check, conformance), with a fine reference (accuracy),
and how fast each runs (speed)?

Each experiment has ``run(...) -> Result`` (:mod:`biped_bench.experiments.result`: the rows,
the files written, a summary), which writes what its command writes and raises
:class:`~biped_bench.experiments.result.InputError` for bad input before any work; the table its command prints is built beside it (``check.model_table``,
``conformance.table``, ``speed.table``, ``accuracy.table``, ``listing.table``). One torque
generator (:mod:`.torques`) drives every open-loop sequence of the group.
"""
