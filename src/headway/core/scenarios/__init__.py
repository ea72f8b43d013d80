"""Scenario files and their checks: the scenario's parts (``spec``), the TOML schema
(``parse``) and its CSV tables (``tables``, ``fields``), the path sets (``paths``,
``paths_kernels``), the physics checks (``validate``), :class:`Scenario` (``scenario``), the
built-in scenarios (``builtins``, ``builtin/*.toml``) and the writer (``write``). Imports
nothing of headway but :mod:`headway.core.files` (docs/architecture.md)."""
