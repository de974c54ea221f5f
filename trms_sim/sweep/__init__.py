"""Parameter sweeps and Monte Carlo studies: spec, expansion, execution on Dask, results.

A sweep file names one or more base experiments and the config keys to vary (see
``docs/sweeps.md``). :func:`load_sweep` expands it into runs, one per (point, base experiment,
controller); every run carries its own single-controller resolved config (TOML text), so a run
is reproducible with ``trms run`` alone, and its id is the hash of that text. :func:`run_sweep`
executes the runs not yet done on a Dask cluster (or in-process) and writes each run's record
as soon as it completes; :func:`write_results` aggregates the records into one table.

Only the client writes files: workers return their results (and, when recording, the bytes
of the ``.rrd`` and ``.npz`` files), so workers need no shared filesystem with the client.
Dask is imported inside the functions that use it, so ``trms`` starts fast.

Modules, in import order: :mod:`~trms_sim.sweep.spec` (the file's schema),
:mod:`~trms_sim.sweep.expand` (values and runs), :mod:`~trms_sim.sweep.records` (one run: the
task and its record file, shared with ``trms tune``), :mod:`~trms_sim.sweep.batches` (runs
grouped into lockstep batches, a batch as one task), :mod:`~trms_sim.sweep.results` (the
table), :mod:`~trms_sim.sweep.tasks` (the tasks, here or on Dask, shared with ``trms tune``),
:mod:`~trms_sim.sweep.execute` (the lock, resume, the local cluster). The figures of a sweep
are in :mod:`trms_sim.figures.sweeps`.
"""

from trms_sim.sweep.batches import (
    DEFAULT_BATCH_SIZE,
    BatchPlan,
    batch_key,
    batch_trajectories,
    plan_batches,
    run_group,
)
from trms_sim.sweep.execute import (
    LOCK_NAME,
    SweepBusyError,
    SweepInterruptedError,
    SweepResult,
    quiet_dask_logs,
    quiet_local_shutdown,
    run_sweep,
    start_local_cluster,
)
from trms_sim.sweep.expand import (
    RunSpec,
    Sweep,
    cell_value,
    grid_values,
    load_sweep,
    plain_value,
    random_values,
    toml_value,
)
from trms_sim.sweep.records import (
    json_bytes,
    load_record,
    new_record,
    record_outcome,
    run_one,
    save_record,
    spec_dict,
    write_atomic,
)
from trms_sim.sweep.results import (
    FIXED_COLUMNS,
    arrow_column,
    collect_rows,
    flatten_metrics,
    read_results,
    write_results,
)
from trms_sim.sweep.spec import (
    CONTROLLERS_KEY,
    STATUSES,
    SweepConfig,
    SweepSpec,
    VarySpec,
    parse_sweep,
)
from trms_sim.sweep.tasks import (
    default_workers,
    group_key,
    lost_worker_error,
    run_tasks,
    worker_threads,
)

__all__ = [
    "CONTROLLERS_KEY",
    "DEFAULT_BATCH_SIZE",
    "FIXED_COLUMNS",
    "BatchPlan",
    "LOCK_NAME",
    "STATUSES",
    "RunSpec",
    "Sweep",
    "SweepBusyError",
    "SweepConfig",
    "SweepInterruptedError",
    "SweepResult",
    "SweepSpec",
    "VarySpec",
    "arrow_column",
    "batch_key",
    "batch_trajectories",
    "cell_value",
    "collect_rows",
    "default_workers",
    "flatten_metrics",
    "grid_values",
    "group_key",
    "json_bytes",
    "load_record",
    "load_sweep",
    "lost_worker_error",
    "new_record",
    "parse_sweep",
    "plan_batches",
    "plain_value",
    "quiet_dask_logs",
    "quiet_local_shutdown",
    "random_values",
    "read_results",
    "record_outcome",
    "run_group",
    "run_one",
    "run_sweep",
    "run_tasks",
    "save_record",
    "spec_dict",
    "start_local_cluster",
    "toml_value",
    "write_atomic",
    "worker_threads",
    "write_results",
]
