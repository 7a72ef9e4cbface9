"""The runtime: load a spec, build and call the generated code, simulate it.

- ``api``: ``load``, ``Spec``, ``CompiledModel``;
- ``compile_cache``: compilations kept under a hash of the spec and the compiler;
- ``simulate``: consistent initial values, integration, summary, plots;
- ``sweep`` (with ``sweep_points``, ``sweep_plot``): parameter sweeps on Dask into Zarr.
- ``sensitivity``: forward sensitivities dy/dp integrated with the state;
- ``fit``: least-squares fit of parameters to measurements, with the sensitivities.

May import: everything below it (``driver`` and the stages); never the CLI.
"""
