"""Turbidity sweeps and pretraining sets: plans (:mod:`.plan`), a resumable run into the MuS-Polar3D
layout (:mod:`.run`, :mod:`.state`, :mod:`.layout`) and where jobs run (:mod:`.executors`: this
process, a process pool, Dask)."""
