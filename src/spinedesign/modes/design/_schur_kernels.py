"""Design mode: the per-frame elimination of the angle blocks, in numba.

:meth:`spinedesign.modes.design.solvers._Model.normal_equations` gets each
frame's exact derivative blocks from the compiled CasADi kernel (one row per
frame, the layout of :func:`spinedesign.modes.design.solvers.frame_kernel`)::

    [vec(H_qq), vec([H_qt  g_q]), nonzeros(H_tt), g_t]

and :func:`schur_accumulate` folds a block of such rows into the Schur
complement of the angle blocks in one call, without numpy's temporaries. Per
frame: the angles at a bound whose gradient points out of the box are held
(their rows and columns of ``H_qq`` and their rows of ``[H_qt g_q]`` are
zeroed, their diagonal set to one), and ``K = H_qq^-1 [H_qt g_q]`` is solved
by Gaussian elimination with partial pivoting (n <= 8); then for the block

    S -= B' K_t,   s -= B' K_g,   gram += sum nonzeros(H_tt),   s += sum g_t

with ``B`` the held ``H_qt`` of every frame stacked, as one matrix product
(BLAS). Serial: the block is 256 frames, and a pass over the 6,115 frames of
the bundled study takes ~3.5 ms with four joints (numpy took ~10 ms).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from spinedesign.files import numba_cache

numba_cache.install()  # a damaged cache file is a miss, not a traceback


@njit(cache=True, error_model="numpy")
def schur_accumulate(out, q, lo, hi, n, pdim, ngram, s_aug, gram, b_buf, k_out, free_out):
    """Fold the kernel rows ``out`` (v, width) at angles ``q`` (v, n), bounds
    ``lo``/``hi`` (rad), into ``s_aug`` (P, P+1: ``[S  s]``) and ``gram``
    (ngram), in place. Writes each frame's back-substitution ``K`` into
    ``k_out`` (v, n, P+1) and its free mask into ``free_out`` (v, n);
    ``b_buf`` (>= v*n, P) is scratch."""
    v = out.shape[0]
    nn = n * n
    og = nn + n * (pdim + 1)
    ot = og + ngram
    pc = pdim + 1
    a = np.empty((n, n))
    free = np.empty(n, dtype=np.bool_)
    for t in range(v):
        # The free mask: an angle at a bound whose gradient points out is held.
        for i in range(n):
            g = out[t, nn + pdim * n + i]
            qi = q[t, i]
            fixed = (qi <= lo + 1e-12 and g > 0) or (qi >= hi - 1e-12 and g < 0)
            free[i] = not fixed
            free_out[t, i] = not fixed
        x = k_out[t]
        for i in range(n):
            for j in range(n):
                a[i, j] = out[t, i * n + j] if (free[i] and free[j]) else 0.0
            a[i, i] += 1e-12 + (0.0 if free[i] else 1.0)
            f = 1.0 if free[i] else 0.0
            for c in range(pdim):
                val = out[t, nn + c * n + i] * f
                x[i, c] = val
                b_buf[t * n + i, c] = val
            x[i, pdim] = out[t, nn + pdim * n + i] * f
        # x <- a^-1 x: Gaussian elimination with partial pivoting.
        for col in range(n):
            piv = col
            best = abs(a[col, col])
            for r in range(col + 1, n):
                if abs(a[r, col]) > best:
                    best = abs(a[r, col])
                    piv = r
            if piv != col:
                for c in range(n):
                    tmp = a[col, c]
                    a[col, c] = a[piv, c]
                    a[piv, c] = tmp
                for c in range(pc):
                    tmp = x[col, c]
                    x[col, c] = x[piv, c]
                    x[piv, c] = tmp
            inv = 1.0 / a[col, col]
            for r in range(col + 1, n):
                f = a[r, col] * inv
                for c in range(col + 1, n):
                    a[r, c] -= f * a[col, c]
                for c in range(pc):
                    x[r, c] -= f * x[col, c]
        for col in range(n - 1, -1, -1):
            for r in range(col + 1, n):
                f = a[col, r]
                for c in range(pc):
                    x[col, c] -= f * x[r, c]
            inv = 1.0 / a[col, col]
            for c in range(pc):
                x[col, c] *= inv
        for j in range(ngram):
            gram[j] += out[t, og + j]
        for p in range(pdim):
            s_aug[p, pdim] += out[t, ot + p]
    s_aug -= np.dot(b_buf[:v * n].T, k_out.reshape(v * n, pc))
