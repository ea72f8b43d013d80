"""A scenario as the arrays the engine reads: the compiled network's index arrays
(``network``), :class:`Params`, everything constant during an episode (``params``), and the
``Params`` of a day that differs (``days``). Imports :mod:`headway.core.scenarios` and
:mod:`headway.core.engine` (docs/architecture.md)."""
