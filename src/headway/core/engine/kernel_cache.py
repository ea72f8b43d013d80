"""Keep numba's cached machine code of the kernel in step with the modules it inlines.

numba keys the on-disk cache of :func:`headway.core.engine.kernel.simulate_kernel` on the source of
``core/engine/kernel.py`` alone. The kernel also compiles in the code of the modules it inlines and
the constants it reads, so after an edit to one of those (or an upgrade that changed only them), the
old machine code would be loaded. A hash of those modules' sources is kept beside the cache; when it
differs, the kernel's cache files are deleted and the kernel is compiled again on first use.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from headway.core.engine import equations, kernel, layout, node_model, ops, phases, route_choice

__all__ = ["drop_stale_kernel_cache", "kernel_is_cached"]

_INLINED = (equations, layout, node_model, ops, phases, route_choice)
_STAMP = "kernel.inlined-sources.sha256"


def _sources_digest() -> str:
    h = hashlib.sha256()
    for module in _INLINED:
        h.update(Path(str(module.__file__)).read_bytes())
    return h.hexdigest()


def _cache_folder() -> Path | None:
    folder = getattr(getattr(kernel.simulate_kernel, "_cache", None), "_cache_path", None)
    return None if folder is None else Path(folder)


def kernel_is_cached(cache_dir: Path | None = None) -> bool:
    """Whether numba's cache (in ``cache_dir``, default the kernel's cache folder) holds
    compiled machine code of the kernel, so that its first call loads it instead of compiling
    it (about a minute, docs/viewer.md; once for one state and once for lane blocks). True
    also when the folder cannot be found (nothing is known, so nothing is to be said)."""
    cache_dir = _cache_folder() if cache_dir is None else cache_dir
    if cache_dir is None:
        return True
    try:
        return any(cache_dir.glob("kernel.simulate_kernel-*.nbc"))
    except OSError:
        return True


def drop_stale_kernel_cache(cache_dir: Path | None = None) -> int:
    """Delete the kernel's cached machine code if the modules it inlines changed since the
    stamp in ``cache_dir`` (default: the kernel's numba cache folder) was written; then write
    the stamp. Returns the number of cache files deleted (0 if the stamp matched, or if the
    folder cannot be found or written, when numba's own behaviour is left as it is)."""
    cache_dir = _cache_folder() if cache_dir is None else cache_dir
    if cache_dir is None:
        return 0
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
