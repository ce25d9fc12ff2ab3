"""``rcci-cosim campaign``: seeds x scenarios x controllers x parameter grids, with statistics.

Campaign file (TOML)::

    name = "fig5-seeds"
    scenarios = ["fig5a", "fig5b"]        # names in models/scenarios/ or .toml paths
    controllers = ["PSSC", "DSMC"]        # ours (PSSC, DSMC, PSSC+; built if missing) or FMU paths
    plant = "models/fmu/RCCIEngine.fmu"   # optional, default ours
    seeds = { from = 1, count = 100 }     # or a list [1, 5, 9]; sets the plant's `seed`
    order = "gauss-seidel"                # optional, else each scenario's
    cycles = 100                          # optional, else each scenario's
    map = "map.toml"                      # optional connection map, as `run --map`
    [set]                                 # fixed overrides, as `run --set`
    "plant.cv_CA50" = 2.0
    [grid]                                # optional: every combination of these values
    "controller.N" = [3, 5, 10]

A relative path is taken from the working folder if it exists there, else
from the campaign file's folder. One job is one scenario x
controller x seed x grid point (:func:`expand`); it is exactly
``rcci-cosim run SCENARIO --plant P --controller C [--order O] [--cycles N]
[--map M] --set plant.seed=S --set ... --out DIR/runs/<job-id>``
(:meth:`Job.run_args`). The job id is a hash of the job's complete
specification: the scenario file's and the map's text, the SHA-256 of both
FMUs, order, cycles and every override (:func:`job_id`); any change gives a
new id, the same job the same id on every machine.

Results (``DIR``, default ``results/campaigns/<name>``)::

    DIR/runs/<job-id>/<controller>.csv, .json, _timing.csv   as `run` writes them
    DIR/runs/<job-id>/job.json        the job's keys and run arguments
    DIR/runs/<job-id>/result.json     status, exit code, error, cycles done, wall time
    DIR/campaign.csv                  one row per job: keys, every metric, status, error, wall time
    DIR/summary.md                    per scenario x controller (x grid point): mean, std, p5, p50,
                                      p95 of each metric; paired controller differences per seed
    DIR/boxplots.png                  box plots of the main metrics
    DIR/traces_<scenario>[_<point>].png   all seeds' CA50/IMEP traces, the per-cycle median bold

Resumable: a job whose ``result.json`` says ``completed`` is skipped; a job that
failed or never finished is run again. Ctrl-C stops the executor; every
finished job stays and the tables are written for what is there. A failed
job is recorded (status, error) and never stops the campaign. Exit status: 0
every job completed, 1 some job failed, 2 unusable input (one line), 130
interrupted (Ctrl-C), as every command.

Executors (:func:`run_campaign`): the job runner's local pool
(:func:`cosim.runtime.jobs.run_jobs`), or Dask (:func:`~cosim.tools.campaign.executors._run_dask`: one task per job;
the files travel as scattered bytes and are cached on each worker by SHA-256;
the task runs the job in the Dask worker's own isolated worker process,
:func:`~cosim.tools.campaign.executors._execute_here`). Either way no job runs in the CLI's process.

Modules: :mod:`~cosim.tools.campaign.file` (the schema), :mod:`~cosim.tools.campaign.expand` (jobs and
their ids), :mod:`~cosim.tools.campaign.store` (the results folder), :mod:`~cosim.tools.campaign.summary`
(statistics), :mod:`~cosim.tools.campaign.figures`, :mod:`~cosim.tools.campaign.executors`,
:mod:`~cosim.tools.campaign.run`.
"""
from cosim.tools.campaign.executors import job_spec, record_of  # noqa: F401
from cosim.tools.campaign.expand import FORMAT, Job, check, expand, job_id  # noqa: F401
from cosim.tools.campaign.file import Campaign, CampaignError, load_campaign  # noqa: F401
from cosim.tools.campaign.figures import plot_boxes, plot_traces  # noqa: F401
from cosim.tools.campaign.run import run_campaign, write_reports  # noqa: F401
from cosim.tools.campaign.store import (DONE, flat_metrics, is_done, job_csv, job_dir, job_metrics,  # noqa: F401
                                        job_row, read_result, write_result, write_table)
from cosim.tools.campaign.summary import MAIN_METRICS, groups, paired, stats, tally, write_summary  # noqa: F401
