"""`eleg sweep`: one simulation per point of a parameter grid, run on Dask distributed.

A sweep run directory (`runs/<time>_<names>_sweep/`) holds what is needed to resume it:
`sweep.toml` (configs, axes, duration), `configs/<name>.toml` and `profiles/<name>.toml` (the
resolved bases), and `sweep.parquet/`, the results appended as points finish, so a crash or a
Ctrl-C keeps what finished. `plan` says what a sweep is, `results` how its rows are kept, `run`
how its points run on Dask.
"""

from eleg_cli.pipelines.sweep.plan import (
    SWEEP,
    Point,
    SweepError,
    SweepPlan,
    is_sweep,
    load_plan,
    plan_sweep,
    write_best_config,
)
from eleg_cli.pipelines.sweep.results import (
    FLUSH_S,
    OBJECTIVE,
    RESULTS,
    ResultsWriter,
    best_rows,
    flatten_summary,
    read_results,
    results_schema,
    sweep_table,
)
from eleg_cli.pipelines.sweep.run import (
    SweepOptions,
    SweepOutcome,
    capped_workers,
    check_scheduler,
    default_workers,
    open_client,
    run_point,
    run_sweep,
)

__all__ = [
    "FLUSH_S",
    "OBJECTIVE",
    "RESULTS",
    "SWEEP",
    "Point",
    "ResultsWriter",
    "SweepError",
    "SweepOutcome",
    "SweepPlan",
    "best_rows",
    "capped_workers",
    "check_scheduler",
    "default_workers",
    "flatten_summary",
    "is_sweep",
    "load_plan",
    "open_client",
    "plan_sweep",
    "read_results",
    "results_schema",
    "run_point",
    "SweepOptions",
    "run_sweep",
    "sweep_table",
    "write_best_config",
]
