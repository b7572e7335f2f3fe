"""Monte Carlo harness: chunked trial runs, metrics with confidence intervals, sweeps.

    tally = run(model, sampler, n_trials=100_000, seed=0, pfa=0.003)
    print(metrics(tally))

A *sampler* makes the trials: `sampler(keys, index) -> Trials`, with one PRNG key per
trial and the trials' global indices (so per-trial fault tables can be sliced). Trial t
depends on its key alone, so a run in chunks equals one unchunked run bit for bit, and
memory stays bounded (one chunk of readings and diagnoses at a time).

Sweeps write one JSON line per finished point and skip finished points when rerun, so
an interrupted sweep resumes without redoing or losing work: killed at any byte, it
keeps every finished point, and processes sharing a file write each point once.

Over time: `run_series` runs `diagnose_series` in chunks of a `SeriesTrials` sampler
and tallies each persistence rule's time metrics (`series_metrics`).

Bad options raise `TypeError` / `ValueError` naming the argument before any work, and
the sampler's output is checked before it is diagnosed (see docs/bad_input.md).
"""

from ._metrics import Tally as Tally
from ._metrics import false_alarms as false_alarms
from ._metrics import fom_interval as fom_interval
from ._metrics import metrics as metrics
from ._metrics import tally as tally
from ._metrics import wilson as wilson
from ._run import Progress as Progress
from ._run import Trials as Trials
from ._run import chunks as chunks
from ._run import diagnosed_chunks as diagnosed_chunks
from ._run import run as run
from ._run import trial_keys as trial_keys
from ._series import SeriesTally as SeriesTally
from ._series import SeriesTrials as SeriesTrials
from ._series import run_series as run_series
from ._series import series_metrics as series_metrics
from ._sweep import sweep as sweep

__all__ = [
    "SeriesTally",
    "SeriesTrials",
    "Tally",
    "Trials",
    "chunks",
    "diagnosed_chunks",
    "false_alarms",
    "fom_interval",
    "metrics",
    "run",
    "run_series",
    "series_metrics",
    "sweep",
    "tally",
    "trial_keys",
    "wilson",
]
