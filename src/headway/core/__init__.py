"""Physics and data, in four rooms and one shared module (docs/architecture.md):
:mod:`~headway.core.simulation` (``step``, ``advance``, ``rollout`` and their results) on
:mod:`~headway.core.arrays` (the network's index arrays and ``Params``), on
:mod:`~headway.core.scenarios` (scenario files, path sets, validation) and
:mod:`~headway.core.engine` (the compiled kernel), which know nothing of each other; all may
use :mod:`~headway.core.files` (every file written). Imports nothing else of headway."""
