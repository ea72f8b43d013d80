"""Keep numba's cached machine code of the kernel in step with the modules it inlines.

numba keys the on-disk cache of :func:`headway.core.kernel.simulate_kernel` on the source of
``core/kernel.py`` alone. The kernel also compiles in the code of the modules it inlines and the
constants it reads, so after an edit to one of those (or an upgrade that changed only them), the
old machine code would be loaded. A hash of those modules' sources is kept beside the cache; when
it differs, the kernel's cache files are deleted and the kernel is compiled again on first use.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from headway.core import equations, kernel, layout, node_model, ops, route_choice, step_parts

__all__ = ["drop_stale_kernel_cache"]

_INLINED = (equations, layout, node_model, ops, route_choice, step_parts)
_STAMP = "kernel.inlined-sources.sha256"


def _sources_digest() -> str:
    h = hashlib.sha256()
    for module in _INLINED:
        h.update(Path(str(module.__file__)).read_bytes())
    return h.hexdigest()


def drop_stale_kernel_cache(cache_dir: Path | None = None) -> int:
    """Delete the kernel's cached machine code if the modules it inlines changed since the
    stamp in ``cache_dir`` (default: the kernel's numba cache folder) was written; then write
    the stamp. Returns the number of cache files deleted (0 if the stamp matched, or if the
    folder cannot be found or written, when numba's own behaviour is left as it is)."""
    if cache_dir is None:
        folder = getattr(getattr(kernel.simulate_kernel, "_cache", None), "_cache_path", None)
        if folder is None:
            return 0
        cache_dir = Path(folder)
    digest = _sources_digest()
    stamp = cache_dir / _STAMP
    try:
        if stamp.is_file() and stamp.read_text() == digest:
            return 0
        stale = sorted(cache_dir.glob("kernel.simulate_kernel-*"))
        for path in stale:
            path.unlink(missing_ok=True)
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        return 0
    return len(stale)
