"""Apart from the core: the notebooks' study helpers (`neuroevo.analysis.studies`). The core
(run, study, the tasks and what they build on) never imports this package; the figures a run
and its tasks draw are `neuroevo.plots`."""
