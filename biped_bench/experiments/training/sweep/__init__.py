"""``biped-bench sweep``: a grid of training runs (engines x algorithms x presets x seeds).

Each grid point is one ordinary run folder, ``OUT/ENGINE-ALGO-PRESET-sSEED``, made and trained
in a process of its own by the training worker (``python -m biped_bench.experiments.training.worker
SPEC.json``, :mod:`biped_bench.experiments.training.worker`), which trains it as ``biped-bench train``
does and records in its config.json the ``biped-bench train`` command that makes it. The name has no timestamp, so running
the same sweep again finds the same folders: a finished run is skipped (nothing is started and
nothing in its folder is touched), any other run is resumed with ``train --resume`` from its
last checkpoint. Killing a sweep, a worker or a machine therefore loses at most the steps since
each run's last checkpoint; rerun the same command to go on.

A run that fails is retried (each retry a ``--resume``) and, if it still fails, is recorded as
failed with its error: failures are data, and the other runs go on. A run that fails with exit
code 2 (bad input, an unusable run folder) is not retried: it would fail the same way again.

Two executors give the same results layout:

- ``local`` (default): a thread pool of ``workers`` threads (default: the number of cores), each
  launching and waiting on one worker process at a time, on a CPU of its own (an SBX run
  is held to one CPU: worker k's runs to the k-th allowed CPU, round robin);
- ``ray``: one Ray task (``num_cpus=1``) per run, each calling :func:`run_one` on whatever
  node Ray places it. Without ``--address`` a local Ray instance with ``workers`` CPUs is
  started; with ``--address`` (e.g. ``auto`` or ``HEAD:6379``) the sweep joins an existing
  cluster and uses all of its CPUs. **Every node must see the results folder at the same path**
  (a shared filesystem such as NFS), and have the same Python environment with biped-bench
  installed: the runs communicate only through their run folders. A local instance runs its
  workers at normal priority; a cluster's nodes run them at the niceness they were started with
  (Ray's default is 15: start the nodes with ``RAY_worker_niceness=0`` if they are shared), and
  each run records its niceness in ``status.json``.

One sweep writes a results folder at a time: a second sweep into it is refused with the first
one's pid and command (the folder's ``.sweep.lock``), and each run is trained by one process at a
time (its own lock, see :mod:`biped_bench.store.runs`). Each ``train`` runs in the results folder, so
what it records (its command, its log) names paths relative to it.

With ``--tensorboard DIR`` every run, new or resumed, is given ``train --tensorboard DIR`` (as a
path relative to the results folder, where it runs): its events go to
``DIR/ENGINE-ALGO-PRESET-sSEED``, named as its run folder, and a resumed run logs on into the
same sub-folder (with Ray, every node must see DIR at the same path too).

``OUT/sweep.csv`` gets one row per grid point (its status, attempts, wall time, steps and final
evaluation) when the sweep ends, after the rows of earlier sweeps into the same folder (a second
sweep with other seeds adds rows, never drops any); each run's stdout and stderr are appended
to ``OUT/NAME/sweep.log``. A grid one of whose folders holds another run (another step budget,
another ``--set``) or no run is refused before anything is started or written: a finished run
is never trained over, nor called failed. At most :data:`MAX_SEEDS` seeds and :data:`MAX_RUNS`
runs make a grid.

The first SIGTERM (or SIGINT, unless the shell started the sweep with it ignored, as ``&`` does)
stops the sweep: each run is stopped at its next step and stays resumable, sweep.csv is written
and the command exits 130; any later signal is ignored, so the exit status does not depend on
when they come.

The parts: :mod:`.grid` (the runs and their names), :mod:`.folder` (what a results folder may
take, sweep.csv's rows), :mod:`.local` (a run's attempts, the local executor), :mod:`.ray_tasks`
(the Ray executor), :mod:`.live` (the live summary), :mod:`.api` (:func:`run`, :func:`sweep`),
:mod:`.table` (what ``biped-bench sweep``, in :mod:`biped_bench.cli.training`, prints); the stop signals are
:func:`biped_bench.process.interrupt.catch_stop_signals` and :func:`~biped_bench.process.interrupt.stoppable`.
"""

from biped_bench.experiments.training.sweep.api import (EXECUTORS, SweepResult, SweepSpec, plan, run,  # noqa: F401
                                                        sweep, sweep_args)
from biped_bench.experiments.training.sweep.table import (EXIT_INTERRUPTED, SIGNAL_AT_START_ENV,  # noqa: F401
                                                            results_table)
from biped_bench.experiments.training.sweep.folder import (LOG_NAME, SWEEP_COLUMNS, SWEEP_LOCK,  # noqa: F401
                                                           SweepRefusedError, check_grid)
from biped_bench.experiments.training.sweep.grid import (MAX_RUNS, MAX_SEEDS, RunSpec, check_randomized,  # noqa: F401
                                                         expand_grid, parse_names, parse_seeds)
from biped_bench.experiments.training.sweep.local import (EXIT_BAD_INPUT, SIGNAL_AGAIN_ENV, _train_command,  # noqa: F401
                                                          default_workers, run_one)
from biped_bench.experiments.training.sweep.ray_tasks import RAY_TASK_RETRIES  # noqa: F401
