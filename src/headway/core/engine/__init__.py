"""The compiled engine: the numba kernel (``kernel``), a driver of one inlined function per
phase of a step (``equations``, ``node_model``, ``route_choice``, ``phases``), its lane
operations (``ops``), the layout of its packed tables (``layout``) and the stamp of its
on-disk cache (``kernel_cache``). Imports nothing else of headway: it knows arrays, not
scenarios (docs/architecture.md)."""
