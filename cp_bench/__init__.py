"""The project's benchmarks (``cp-bench NAME``), kept apart from the runtime packages.

They import the runtime packages (``cp_schemas``, ``cp_agent``, ``cp_fusion_server``,
``sim_bridge``) like any user; nothing in the runtime imports them (``tests/test_layering.py``).
One module per benchmark, named after its subcommand (``cli`` lists them); ``kernels_prev``
holds the previous ways of the rewritten geometry kernels, the reference the kernel table and
``tests/test_core_kernels.py`` compare the current ones with.
"""

__all__: list[str] = []
