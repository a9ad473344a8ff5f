"""Per-frame fit of a chain with fixed geometry (the paper's model, Sec. II.C).

For each frame the joint angles minimise the sum of squared distances between
virtual and measured markers (paper eq. 2); missing samples drop out of that
frame's sum. Angles may be bounded.

Why it is fast
--------------
With the geometry fixed, every virtual marker is linear in the unit vectors
``(cos psi_b, sin psi_b)`` of the absolute link angles. The frame's cost is
therefore a small trigonometric polynomial::

    E(psi) = K + 2 sum_{b<b'} (alpha_bb' cos(psi_b' - psi_b) - beta_bb' sin(psi_b' - psi_b))
               - 2 sum_b (gamma_b cos psi_b - delta_b sin psi_b)

whose coefficients come from the geometry and the data by a few matrix
products over all frames. Each Newton step then costs O(n^2) per frame,
independent of the number of markers, and all frames of all structures with
the same joint count are solved in one call of the compiled kernels of
:mod:`spinedesign.kinematics._kernels`, in parallel. The coefficients are checked against
the chain's own forward kinematics (:mod:`spinedesign.kinematics.chain`) in the tests and
every reported error is recomputed from the forward kinematics.

Internally angles are counter-clockwise (``psi``); the public angles are the
chain's forward-positive ones (``q = -psi``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from functools import lru_cache
from itertools import combinations

import numpy as np

from spinedesign import interrupt
from spinedesign.kinematics import _kernels
from spinedesign.kinematics.chain import Chain, Structure, forward
from spinedesign.study.fitdata import FitData

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SolverOptions:
    """Settings of the batched per-frame Newton solver.

    Attributes
    ----------
    max_iter : int
        Newton iterations per frame.
    step_tol_rad : float
        A frame has converged when its full Newton step moves no angle more
        than this. That step is still taken, and with quadratic convergence
        the remaining angle error is of order its square (1e-10 rad), far
        below anything a cost in m^2 can resolve.
    n_random_starts : int
        Random restarts per frame in the multi-start check.
    seed : int
        Seed of the multi-start check.
    """

    max_iter: int = 60
    step_tol_rad: float = 1e-5
    n_random_starts: int = 3
    seed: int = 0


class ErrorSummary:
    """Derived errors of anything with ``sse_m2``, ``n_samples`` and
    ``n_unconverged``."""

    sse_m2: float
    n_samples: int
    n_unconverged: int

    @property
    def mse_m2(self) -> float:
        """Mean squared marker distance, m^2 (the paper's average squared error)."""
        return self.sse_m2 / max(self.n_samples, 1)

    @property
    def rms_m(self) -> float:
        return float(np.sqrt(self.mse_m2))

    @property
    def converged(self) -> bool:
        return self.n_unconverged == 0


@dataclass(frozen=True)
class FitResult(ErrorSummary):
    """The fit of one structure to all frames.

    Angles are forward-positive radians relative to the lower link; errors are
    in metres over every observed marker sample.
    """

    structure: Structure
    chain: Chain
    q: np.ndarray  # (n_frames, n_joints), rad
    sse_m2: float
    n_samples: int
    max_m: float
    trial_sse_m2: np.ndarray  # (n_trials,)
    trial_samples: np.ndarray  # (n_trials,)
    n_unconverged: int
    iterations: int
    restart_improved_frames: int = 0
    restart_gain_m2: float = 0.0


# --------------------------------------------------------------------------- #
# Coefficients of the reduced cost.
# --------------------------------------------------------------------------- #
def _link_vectors(chain: Chain) -> np.ndarray:
    """``v[i, b]``: the vector that link b contributes to marker i, shape (M, n, 2).

    ``p_i = c_1 + sum_b Rot(psi_b) v[i, b]`` for markers on links >= 1.
    """
    s = chain.structure
    c, r = chain.centres, chain.shape
    v = np.zeros((s.n_markers, s.n_joints, 2))
    for i, a in enumerate(s.link_of_marker):
        if a == 0:
            continue
        for b in range(1, a):
            v[i, b - 1] = c[b] - c[b - 1]
        v[i, a - 1] = r[i] - c[a - 1]
    return v


@lru_cache(maxsize=None)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays (b, b') of the pairs b < b' of n joints."""
    pr = np.array(list(combinations(range(n), 2)), dtype=int).reshape(-1, 2)
    return pr[:, 0], pr[:, 1]


@lru_cache(maxsize=None)
def _pair_table(n: int) -> np.ndarray:
    """The pairs (b, b'), b < b', as a (P, 2) int array."""
    b0, b1 = _pairs(n)
    return np.ascontiguousarray(np.stack([b0, b1], axis=1).astype(np.int64))


#: Compiled chunks per kernel call (of at most 256 per batch): a signal waits
#: for at most an eighth of a batch's solve, and eight dispatches cost nothing.
_CHUNKS_PER_CALL = 32


def _chunk_calls(n_prob: int) -> list[tuple[int, int]]:
    """(first, end) kernel chunks of each call over ``n_prob`` problems."""
    total = int(_kernels.n_chunks(n_prob))
    return [(a, min(a + _CHUNKS_PER_CALL, total)) for a in range(0, total, _CHUNKS_PER_CALL)]


@dataclass(frozen=True)
class _Batch:
    """The per-(frame, structure) problems of chains with the same joint count.

    Problem ``k = s * n_frames + t`` is frame t of chain s. Its pair
    coefficients depend only on the chain and on the frame's pattern of
    missing markers, so they are stored once per (chain, pattern); the data
    terms are stored per frame as the matrix products produce them (see
    :mod:`spinedesign.kinematics._kernels`). ``problems`` selects a subset.
    """

    n: int
    n_frames: int
    pattern: np.ndarray  # (T,) pattern index of each frame
    segment: np.ndarray  # (T,) trial of each frame: warm starts do not cross trials
    n_patterns: int
    alpha: np.ndarray  # (S * n_patterns, P)
    beta: np.ndarray  # (S * n_patterns, P)
    gamma: np.ndarray  # (T, S * n)
    delta: np.ndarray  # (T, S * n)
    const: np.ndarray  # (T, S)
    lo: np.ndarray  # (n,) ccw lower bound
    hi: np.ndarray  # (n,)
    problems: np.ndarray  # (K,)

    @property
    def size(self) -> int:
        return int(self.problems.shape[0])

    def take(self, idx: np.ndarray) -> "_Batch":
        return replace(self, problems=self.problems[idx])

    def scale(self) -> np.ndarray:
        """Magnitude of each problem's constant term (rounding scale of E)."""
        t = self.problems % self.n_frames
        return np.abs(self.const[t, self.problems // self.n_frames])

    def _tables(self):
        return (self.problems, self.n_frames, self.n_patterns, self.pattern, self.alpha, self.beta,
                self.gamma, self.delta, self.const)

    def energy(self, u: np.ndarray) -> np.ndarray:
        """Cost at ccw relative angles u, shape (K, n) -> (K,), m^2."""
        u = np.ascontiguousarray(u, dtype=float)
        out = np.empty(u.shape[0])
        for first, end in _chunk_calls(u.shape[0]):
            with interrupt.deferred():
                _kernels.energies(u, *self._tables(), _pair_table(self.n), out, first, end)
        return out

    def solve(self, u0: np.ndarray, opts: SolverOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Minimise every problem from u0 (K, n). Returns (u, energy,
        converged, max iterations)."""
        u = np.array(u0, dtype=float, order="C")
        bounds = np.ascontiguousarray(np.stack([self.lo, self.hi]))
        k = u.shape[0]
        conv, iters, energy = np.zeros(k, dtype=bool), np.zeros(k, dtype=np.int64), np.zeros(k)
        for first, end in _chunk_calls(k):
            with interrupt.deferred():  # a signal is answered between calls, never inside one
                _kernels.solve(u, *self._tables(), bounds, _pair_table(self.n), opts.max_iter, opts.step_tol_rad,
                               self.segment, conv, iters, energy, first, end)
        return u, energy, conv, int(iters.max(initial=0))


def _coefficients(chains: list[Chain], data: FitData, lo: np.ndarray, hi: np.ndarray) -> _Batch:
    """Coefficients of the reduced cost of every frame for chains sharing a
    joint count, by a few matrix products over all frames and chains."""
    n, n_chains, t = chains[0].n_joints, len(chains), data.n_frames
    n_markers = data.n_markers
    b0, b1 = _pairs(n)
    w = data.weights  # (T, M)
    m = data.xy0  # (T, M, 2)
    patterns, pattern = data.patterns
    w_pat = patterns.astype(float)
    v = np.stack([_link_vectors(ch) for ch in chains], axis=1)  # (M, S, n, 2)
    c1 = np.stack([ch.centres[0] for ch in chains])  # (S, 2)
    moving = np.stack([ch.structure.link_of_marker > 0 for ch in chains], axis=1)  # (M, S)
    shape = np.stack([ch.shape for ch in chains], axis=1)  # (M, S, 2)
    a_im = np.einsum("mspk,mspk->msp", v[:, :, b0], v[:, :, b1])
    b_im = v[:, :, b0, 0] * v[:, :, b1, 1] - v[:, :, b0, 1] * v[:, :, b1, 0]
    vv = np.einsum("msbk,msbk->msb", v, v)  # (M, S, n)
    wm = w[..., None] * m  # (T, M, 2)
    # gamma_b = sum_i w_i (m_i - c1).v_ib and delta_b = sum_i w_i (m_i - c1) x v_ib
    c1v = np.einsum("sk,msbk->msb", c1, v)
    c1xv = c1[None, :, None, 0] * v[..., 1] - c1[None, :, None, 1] * v[..., 0]
    flat = lambda x: x.reshape(n_markers, -1)  # noqa: E731 - (M, S, K) -> (M, S*K)
    gam = wm[..., 0] @ flat(v[..., 0]) + wm[..., 1] @ flat(v[..., 1]) - w @ flat(c1v)
    dlt = wm[..., 0] @ flat(v[..., 1]) - wm[..., 1] @ flat(v[..., 0]) - w @ flat(c1xv)
    # const = sum_i w_i (|v_i|^2 + |m_i - c1|^2) on links, w_i |r_i - m_i|^2 on the base
    anchor = np.where(moving[..., None], c1[None], shape)  # (M, S, 2)
    fixed_sq = np.where(moving, vv.sum(-1) + (c1 ** 2).sum(-1)[None], (shape ** 2).sum(-1))  # (M, S)
    const = ((w * (m ** 2).sum(-1)).sum(1)[:, None] + w @ fixed_sq
             - 2.0 * (wm[..., 0] @ anchor[..., 0] + wm[..., 1] @ anchor[..., 1]))

    def per_pattern(x: np.ndarray) -> np.ndarray:  # (M, S, K) -> (S * n_patterns, K)
        k = x.shape[2]
        y = (w_pat @ flat(x)).reshape(len(w_pat), n_chains, k)
        return np.ascontiguousarray(y.transpose(1, 0, 2).reshape(n_chains * len(w_pat), k))

    return _Batch(n, t, pattern, np.asarray(data.trial_of_frame, np.int64), len(w_pat),
                  per_pattern(a_im), per_pattern(b_im), np.ascontiguousarray(gam), np.ascontiguousarray(dlt),
                  np.ascontiguousarray(const), np.asarray(lo, float), np.asarray(hi, float),
                  np.arange(n_chains * t, dtype=np.int64))


# --------------------------------------------------------------------------- #
# Public API
# --------------------------------------------------------------------------- #
def procrustes_start(chain: Chain, data: FitData, rotations: "GroupRotations | None" = None) -> np.ndarray:
    """Initial angles from a free rigid fit of each link's markers.

    Each link's markers (with the marker at its joint) are rotated onto the
    measured ones by 2D Procrustes; the differences of those absolute angles
    are the relative angles. Shape (n_frames, n_joints), forward-positive rad.
    """
    table = rotations or GroupRotations(chain.shape, data)
    bounds = list(chain.structure.starts) + [chain.structure.n_markers]
    psi = np.stack([table.angle(bounds[a] - 1, bounds[a + 1]) for a in range(chain.n_joints)], axis=1)
    return -np.diff(psi, axis=1, prepend=0.0)


class GroupRotations:
    """Closed-form 2D Procrustes rotations of contiguous marker groups, from
    prefix sums over the markers (every group in O(1) per frame)."""

    def __init__(self, reference: np.ndarray, data: FitData):
        w, m = data.weights, data.xy0
        r = np.asarray(reference, float)[None]
        self._cache: dict[tuple[int, int], np.ndarray] = {}
        terms = np.stack([w, w * r[..., 0], w * r[..., 1], w * m[..., 0], w * m[..., 1],
                          w * (r * m).sum(-1), w * (r[..., 0] * m[..., 1] - r[..., 1] * m[..., 0])], axis=-1)
        self._prefix = np.concatenate([np.zeros((len(w), 1, terms.shape[-1])), np.cumsum(terms, axis=1)], axis=1)

    def angle(self, first: int, stop: int) -> np.ndarray:
        """CCW rotation (rad, shape (n_frames,)) that best maps the reference
        markers first..stop-1 onto the measured ones, each group centred."""
        key = (first, stop)
        if key not in self._cache:
            self._cache[key] = self._angle(first, stop)
        return self._cache[key]

    def _angle(self, first: int, stop: int) -> np.ndarray:
        sw, srx, sry, smx, smy, sdot, scrs = np.moveaxis(self._prefix[:, stop] - self._prefix[:, first], -1, 0)
        cnt = np.maximum(sw, 1e-300)
        dot = sdot - (srx * smx + sry * smy) / cnt
        crs = scrs - (srx * smy - sry * smx) / cnt
        return np.arctan2(crs, dot)


def fit_chains(chains: list[Chain], data: FitData, lo_rad: np.ndarray, hi_rad: np.ndarray,
               options: SolverOptions | None = None, multistart: bool = False,
               rotations: "GroupRotations | None" = None, start_q: np.ndarray | None = None) -> list[FitResult]:
    """Fit chains that share a joint count to every frame.

    Parameters
    ----------
    chains : list[Chain]
        Same ``n_joints`` each.
    data : FitData
    lo_rad, hi_rad : np.ndarray
        Joint bounds, shape (n_joints,), forward-positive radians.
    options : SolverOptions
    multistart : bool
        Also restart every frame from the reference posture, from random angles
        within the bounds and from its neighbours' solutions, keeping the best.
        Improvements are counted in the result.
    rotations : GroupRotations, optional
        The Procrustes table of ``data`` for the chains' common shape, to
        share between calls.
    start_q : np.ndarray, optional
        Starting angles (n_frames, n_joints), forward-positive rad, for every
        chain instead of the Procrustes start (a warm start when the geometry
        has changed a little).
    """
    opts = options or SolverOptions()
    lo_ccw, hi_ccw = -np.asarray(hi_rad, float), -np.asarray(lo_rad, float)
    bt = _coefficients(chains, data, lo_ccw, hi_ccw)
    t = data.n_frames
    if rotations is None and start_q is None and _same_shape(chains):
        rotations = GroupRotations(chains[0].shape, data)
    if start_q is not None:
        u0 = np.tile(-np.clip(start_q, lo_rad, hi_rad), (len(chains), 1))
    else:
        u0 = np.concatenate([-procrustes_start(ch, data, rotations) for ch in chains], axis=0)
    u, energy, conv, iters = bt.solve(u0, opts)
    improved = np.zeros(bt.size, dtype=bool)
    gain = np.zeros(bt.size)
    if multistart:
        u, conv, improved, gain = _multistart(bt, u, energy, conv, np.tile(data.trial_of_frame, len(chains)), opts)
    return [_result(ch, data, -u[k * t:(k + 1) * t], conv[k * t:(k + 1) * t], iters,
                    improved[k * t:(k + 1) * t], gain[k * t:(k + 1) * t]) for k, ch in enumerate(chains)]


def _same_shape(chains: list[Chain]) -> bool:
    return all(ch.shape is chains[0].shape or np.array_equal(ch.shape, chains[0].shape) for ch in chains)


def _multistart(bt: _Batch, u: np.ndarray, energy: np.ndarray, conv: np.ndarray, owner: np.ndarray,
                opts: SolverOptions):
    """Restart every problem from the reference posture, random angles and its
    neighbouring frames' optima; keep whatever is lower."""
    rng = np.random.default_rng(opts.seed)
    u, conv = u.copy(), conv.copy()
    best = energy.copy()
    improved = np.zeros(bt.size, dtype=bool)
    lo = np.where(np.isfinite(bt.lo), bt.lo, -np.pi)
    hi = np.where(np.isfinite(bt.hi), bt.hi, np.pi)

    def adopt(idx: np.ndarray, start: np.ndarray) -> bool:
        sub = bt.take(idx)
        uk, ek, ck, _ = sub.solve(start, opts)
        better = ek < best[idx] - 1e-12 * sub.scale()
        j = idx[better]
        u[j], best[j], conv[j] = uk[better], ek[better], ck[better]
        improved[j] = True
        return bool(better.any())

    everything = np.arange(bt.size)
    adopt(everything, np.zeros_like(u))
    for _ in range(opts.n_random_starts):
        adopt(everything, rng.uniform(lo, hi, size=u.shape))
    for _ in range(20):  # warm starts across frames, until no frame improves
        changed = False
        for shift in (1, -1):
            cand = np.clip(np.roll(u, shift, axis=0), bt.lo, bt.hi)
            same = np.roll(owner, shift) == owner
            hope = np.flatnonzero(same & (bt.energy(cand) < best - 1e-12 * bt.scale()))
            if hope.size:
                changed |= adopt(hope, cand[hope])
        if not changed:
            break
    return u, conv, improved, np.maximum(energy - best, 0.0)


def with_angles(fit: FitResult, data: FitData, q: np.ndarray) -> FitResult:
    """``fit`` rescored at other angles (T, n) for the same chain, for angles
    repaired frame by frame: its unconverged count and iterations are kept,
    its restart counts are zero (the caller sets what the repair did)."""
    none = np.zeros(data.n_frames, dtype=bool)
    out = _result(fit.chain, data, np.asarray(q, float), ~none, fit.iterations, none, np.zeros(data.n_frames))
    return replace(out, n_unconverged=fit.n_unconverged)


def _result(chain: Chain, data: FitData, q: np.ndarray, conv: np.ndarray, iters: int,
            improved: np.ndarray, gain: np.ndarray) -> FitResult:
    """Score a solution with the chain's own forward kinematics."""
    diff = forward(chain, q) - data.xy0
    d2 = (diff[..., 0] ** 2 + diff[..., 1] ** 2) * data.weights  # (T, M); explicit: numpy reduces tiny axes slowly
    per_frame = d2 @ np.ones(d2.shape[1])
    n_tr = len(data.trial_names)
    trial_sse = np.bincount(data.trial_of_frame, weights=per_frame, minlength=n_tr)
    trial_n = np.bincount(data.trial_of_frame, weights=data.weights.sum(1), minlength=n_tr)
    return FitResult(
        structure=chain.structure, chain=chain, q=q,
        sse_m2=float(per_frame.sum()), n_samples=int(trial_n.sum()),
        max_m=float(np.sqrt(d2.max())) if d2.size else 0.0,
        trial_sse_m2=trial_sse, trial_samples=trial_n.astype(int),
        n_unconverged=int((~conv).sum()), iterations=int(iters),
        restart_improved_frames=int(improved.sum()), restart_gain_m2=float(gain.sum()),
    )
