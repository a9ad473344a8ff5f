"""Numba's on-disk cache, made tolerant of damaged files.

A cut-short or garbled ``.nbi`` index or ``.nbc`` data file in numba's cache
(``__pycache__`` beside the source, or ``$NUMBA_CACHE_DIR``) makes numba 0.68
raise from ``pickle`` on the first call of the kernel: a traceback on every
later run. Treated here as a cache miss: the kernel is compiled again (and
its index rewritten), with one warning.

:func:`install` wraps private methods of ``numba.core.caching`` (checked
with numba 0.59-0.68); where a numba release lacks them, it does nothing and
numba's own behaviour stands. Every module with ``@njit(cache=True)``
kernels calls it on import.
"""

from __future__ import annotations

import functools
import logging

log = logging.getLogger(__name__)


def install() -> None:
    """Wrap numba's cache reads once (idempotent)."""
    from numba.core import caching

    index_file = getattr(caching, "IndexDataCacheFile", None)
    if index_file is None or getattr(index_file, "_spinedesign_guarded", False):
        return
    if not all(hasattr(index_file, n) for n in ("_load_index", "_load_data", "_data_path")) \
            or not hasattr(caching.Cache, "load_overload"):
        log.debug("numba %s: cache internals differ; damaged cache files are left to numba", caching.__name__)
        return
    load_index, load_data = index_file._load_index, index_file._load_data

    @functools.wraps(load_index)
    def _load_index(self):
        try:
            return load_index(self)
        except Exception as exc:  # pickle raises anything on garbage; numba then overwrites the index
            _damaged(self._index_path, exc)
            return {}

    @functools.wraps(load_data)
    def _load_data(self, name):
        try:
            return load_data(self, name)
        except OSError:
            raise  # numba's own "removed meanwhile" case: a miss
        except Exception as exc:
            _damaged(self._data_path(name), exc)
            raise OSError(str(exc)) from None  # IndexDataCacheFile.load treats OSError as a miss

    index_file._load_index, index_file._load_data = _load_index, _load_data
    index_file._spinedesign_guarded = True
    _install_overload_guard()


_warned: set[str] = set()


def _damaged(path, exc: BaseException) -> None:
    """One warning per damaged file (numba reads an index again to save it)."""
    if str(path) in _warned:
        return
    _warned.add(str(path))
    log.warning("numba cache: %s was damaged (%s); recompiled", path, " ".join(str(exc).split())[:120]
                or type(exc).__name__)


def _install_overload_guard() -> None:
    """Anything else a damaged entry raises while numba rebuilds it: a miss."""
    from numba.core import caching

    load_overload = caching.Cache.load_overload
    if getattr(load_overload, "_spinedesign_guarded", False):
        return

    @functools.wraps(load_overload)
    def guarded(self, sig, target_context):
        try:
            return load_overload(self, sig, target_context)
        except Exception as exc:
            _damaged(self._cache_path, exc)
            return None

    guarded._spinedesign_guarded = True
    caching.Cache.load_overload = guarded
