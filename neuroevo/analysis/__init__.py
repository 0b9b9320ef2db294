"""Apart from the core: figures (`neuroevo.analysis.plots`) and the notebooks' study helpers
(`neuroevo.analysis.studies`)."""
