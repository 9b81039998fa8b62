"""The shipped presets and default configs, as package data: no code, only its YAML files.

`nsf.config.resolve_preset` finds them through ``importlib.resources`` (``files("configs")``),
so an installed wheel or ``pip install .`` resolves ``tiny``, ``real`` and every other preset
as the source tree does. Files: ``job-<name>.yaml`` (`nsf run NAME`), ``nerf-<name>.yaml``,
``triplets-<name>.yaml``, ``train-<name>.yaml`` (a job section's ``preset: NAME``, `nsf scene fit
--preset`, `nsf train NAME`) and ``demo-fast.yaml`` (`nsf demo --fast`).

Why a top-level data package of its own: the layers read configs downward only (factory/,
buffer/ and learner/ never import nsf/; common/ imports nothing of ours), and a package that
holds no code and imports nothing may be read from any layer without breaking that order; it
also keeps the paths the docs and job files use (``nsf run configs/job-real.yaml``) where they
are in the repository. A job file's relative scene paths are read against the job file's folder
(nsf.jobconfig), so the job files here that name captures outside the package (job-real.yaml)
work from the repository, not from an installed copy.
"""
