"""Levenberg–Marquardt bundle adjustment on the reduced camera system (docs/design.md §4.4).

One iteration: analytic Jacobians of all observations (the model, vectorised), Jacobi
scaling of the columns, points eliminated by batched 3×3 Cholesky, the reduced camera system
by grouped products (:mod:`.reduced`), a Cholesky solve, back-substitution for the points.

The trust-region logic follows Ceres' TrustRegionMinimizer with LevenbergMarquardtStrategy:
column scaling 1/(1 + ‖J_i‖) computed at the first iteration; damping D² = clamp(diag(JᵀJ),
min_lm_diagonal, max_lm_diagonal)/radius; a step is accepted when (actual / model cost
decrease) > min_relative_decrease; on success radius /= max(1/3, 1 − (2ρ − 1)³) (at most
max radius) and the decrease factor resets to 2; on failure radius /= decrease factor, which
doubles (that rule: :class:`dgeo_graph.estimate.damping.TrustRegion`). Stops: |Δcost| ≤
function_tolerance·cost, ‖step‖ ≤ parameter_tolerance·(‖x‖ + parameter_tolerance), max
|gradient| ≤ gradient_tolerance, the iteration limit, the minimum radius, or too many
consecutive invalid steps. Cost = ½Σr² (pixels², plus priors).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..damping import TrustRegion
from ._blas import blas_threads
from ._heap import heap_reuse, heap_reuse_depth  # re-exported: the solver's public heap setting
from ._kernels import Workers
from ._observations import jacobi_scale, jacobians, residuals, row_point_sums
from .reduced import Cholesky3, GlobalMap, ReducedStructure

__all__ = ["SolverOptions", "BundleResult", "FinalLinearization", "solve_bundle", "heap_reuse", "heap_reuse_depth"]


@dataclass(frozen=True)
class SolverOptions:
    """Trust-region settings; the defaults are Ceres' Solver::Options defaults except the
    iteration limit (100, as pycolmap's bundle adjuster)."""

    max_iterations: int = 100
    function_tolerance: float = 1e-6
    gradient_tolerance: float = 1e-10
    parameter_tolerance: float = 1e-8
    initial_trust_region_radius: float = 1e4
    max_trust_region_radius: float = 1e16
    min_trust_region_radius: float = 1e-32
    min_lm_diagonal: float = 1e-6
    max_lm_diagonal: float = 1e32
    min_relative_decrease: float = 1e-3
    max_consecutive_invalid_steps: int = 5
    jacobi_scaling: bool = True
    linear_solver: str = "auto"  # "dense" (LAPACK Cholesky), "sparse" or "auto"
    sparse_factorization: str = "auto"  # "cholmod" (scikit-sparse; "auto" where installed) or "superlu"
    blas_threads: int | None = 1  # OpenBLAS threads during the solve; None leaves them (see _blas)
    threads: int = 1  # > 1: the sparse path's Schur products in chunks on this many threads, and as many BLAS threads


@dataclass(frozen=True, eq=False)
class BundleResult:
    """Outcome of :func:`solve_bundle`.

    cameras (C, k), points (P, 3), globals_ (dg,): final parameters (the last accepted ones).
    cost_history: cost after every accepted step, starting with the initial cost.
    iterations: trust-region steps computed, including the one that met a function or
    parameter tolerance (neither successful nor unsuccessful). This equals Ceres'
    num_successful_steps + num_unsuccessful_steps, which count its iteration 0 as a
    successful step but not the final one.
    used / dropped: observation indices (into the caller's arrays) in the cost / excluded
    because they were behind their camera at the start (depth ≤ 0).
    timings: seconds per phase (jacobians, schur, solve, back_substitution, evaluate, total).
    linearization: the :class:`FinalLinearization` when asked for (``keep_linearization``).
    factorization: the reduced system's: ``dense``, ``cholmod`` or ``superlu``.
    """

    cameras: np.ndarray
    points: np.ndarray
    globals_: np.ndarray
    initial_cost: float
    final_cost: float
    cost_history: list
    iterations: int
    successful_steps: int
    unsuccessful_steps: int
    termination: str
    message: str
    used: np.ndarray
    dropped: np.ndarray
    timings: dict = field(default_factory=dict)
    linearization: object = None
    factorization: str = ""

    @property
    def num_observations_used(self) -> int:
        return int(self.used.size)

    @property
    def num_observations_dropped(self) -> int:
        return int(self.dropped.size)

    @property
    def cost_scope(self) -> str:
        """What the cost sums (so it can be compared with another solver's)."""
        return (
            f"1/2 sum of squared residuals (px^2) over the {self.used.size} observations in front of their camera "
            f"at the start ({self.dropped.size} behind a camera excluded throughout), plus prior terms"
        )


@dataclass(frozen=True, eq=False)
class FinalLinearization:
    """The solver's last linearisation, at the returned parameters, for the normal system
    there (:class:`.covariance.NormalSystem`): the structure, the Jacobi-scaled blocks fc
    (N, 2, dc), fg (N, 2, dg) | None, e (2, 3, N) and prior rows [(columns, r, J)], the
    residuals (2, N), the column scale (size,) (scaled J = J·diag(scale)), ``order``
    (N,): the caller's observation of each row, and the points' column scale (3, P)."""

    structure: ReducedStructure
    fc: np.ndarray
    fg: object
    e: np.ndarray
    priors: list
    residuals: np.ndarray
    scale: np.ndarray
    order: np.ndarray
    point_scale: np.ndarray | None = None

    def matches(self, camera_index, point_index) -> bool:
        """True when the rows are exactly these observations in this order."""
        n = len(self.order)
        return (
            len(camera_index) == n
            and bool(np.all(self.order == np.arange(n)))
            and np.array_equal(self.structure.camera_index, camera_index)
            and np.array_equal(self.structure.point_index, point_index)
        )


class _State:
    """Parameters and their cost; the problem's fixed data lives on the solver."""

    def __init__(self, cameras, points, globals_, cost, residuals):
        self.cameras, self.points, self.globals_ = cameras, points, globals_
        self.cost, self.residuals = cost, residuals


@dataclass(frozen=True, eq=False)
class _Linearization:
    """The radius-independent part of a step, in scaled coordinates.

    fc (N, 2, dc), fg (N, 2, dg), a :class:`~.reduced.GlobalMap` or None: the camera and
    global Jacobian blocks; e (2, 3, N):
    point Jacobians; priors: [(columns (M, q), r (M, m), J (M, m, q))]; grad_r (size,),
    grad_p (3, P); norm_r (size,): diag(JᵀJ) of the reduced columns; ftf: Σ FᵀF
    (:class:`~.reduced.CameraNormal`); prior_values: the priors' Σ JᵀJ entries (at the
    structure's extra entries) or None; ee (6, P): Σ E_jᵀE_j per point.
    """

    fc: np.ndarray
    fg: object
    e: np.ndarray
    priors: list
    grad_r: np.ndarray
    grad_p: np.ndarray
    norm_r: np.ndarray
    ftf: object
    prior_values: object
    ee: np.ndarray


class _Solver:
    """One bundle problem: observations (sorted by camera), model, priors and workspace.

    Per-observation arrays are (rows, N) or (N, rows, ·); point arrays are (rows, P); the
    reduced vector is (size,). All linear algebra runs in the Jacobi-scaled coordinates, as in Ceres.
    """

    def __init__(self, model, camera_index, point_index, observed, priors, options, num_cameras, num_points):
        self.model, self.priors, self.options = model, list(priors), options
        self.camera_index, self.point_index = camera_index, point_index
        self.observed = np.ascontiguousarray(observed.T)  # (2, N)
        self.num_points = num_points
        self.structure = ReducedStructure(
            camera_index, point_index, num_cameras, num_points, model.camera_dim, model.global_dim, options.linear_solver, options.sparse_factorization
        )
        # the model on chunks of observations where it allows (models.py: ``chunkable``), else on all at once
        self.model_chunks = self.structure.chunks if getattr(model, "chunkable", False) else [(0, len(self.point_index))]
        self.timings = dict(jacobians=0.0, schur=0.0, solve=0.0, back_substitution=0.0, evaluate=0.0)
        self.scale = None  # (reduced scales (size,), point scales (3, P)) from the first linearisation
        self._prior_columns = None  # the priors' reduced columns, fixed after the first linearisation

    def point_sums(self, rows) -> np.ndarray:
        """Per-observation rows (N,) (an iterable, made one at a time) summed per point -> (k, P)."""
        return row_point_sums(self.point_index, rows, self.num_points)

    # ---- cost -------------------------------------------------------------------------
    def evaluate(self, cameras, points, globals_) -> _State:
        """Residuals (2, N) and cost ½Σr² (plus priors; inf if not finite) at the parameters."""
        t0 = time.perf_counter()
        r = residuals(self.model, cameras, points, globals_, self.camera_index, self.point_index, self.observed, self.model_chunks)
        cost = 0.5 * float(np.dot(r[0], r[0]) + np.dot(r[1], r[1]))
        for prior in self.priors:
            rp = prior.residuals(cameras, globals_)
            cost += 0.5 * float(np.sum(rp * rp))
        if not np.isfinite(cost):
            cost = np.inf
        self.timings["evaluate"] += time.perf_counter() - t0
        return _State(cameras, points, globals_, cost, r)

    # ---- linearisation ----------------------------------------------------------------
    def linearize(self, state: _State):
        """Everything of the step that does not depend on the trust-region radius; the model's
        Jacobians are made chunk by chunk of observations into the scaled blocks
        (:func:`._observations.jacobians`), the first time unscaled, then scaled in place."""
        t0 = time.perf_counter()
        st = self.structure
        get = getattr(self.model, "global_from_camera", None)
        m = get(state.cameras, state.globals_) if st.dg and get is not None else None
        first = self.scale is None
        squares_g = np.empty((st.dg, len(self.point_index))) if first and st.dg else None
        args = (state.cameras, state.points, state.globals_, self.camera_index, self.point_index, self.model_chunks)
        priors = [self._prior_rows(p, state) for p in self.priors]
        if first:  # S's pattern (its sort is the assembly's largest temporary) before the Jacobians exist
            if priors:
                self._prior_values(priors)
            st.prepare(bordered=True)
        fc, e, fg = jacobians(self.model, *args, st.dg if m is None else 0, None if first else self._tables, squares_g)
        if first:
            self.scale = jacobi_scale(st, fc, e, squares_g, priors, self.options.jacobi_scaling)
            del squares_g
            scale_r = self.scale[0]
            self._tables = (np.ascontiguousarray(scale_r[: st.num_cameras * st.dc].reshape(-1, st.dc).T), self.scale[1], scale_r[st.global_columns])
            for s, t in st.chunks:
                fc[s:t] *= np.take(self._tables[0], self.camera_index[s:t], axis=1).T[:, None, :]
                e[:, :, s:t] *= np.take(self._tables[1], self.point_index[s:t], axis=1)
            if fg is not None:
                fg *= self._tables[2]
        scale_r = self.scale[0]
        if m is not None:
            fg = self._global_map(m)
        priors = [(cols, r, jac * scale_r[cols][:, None, :]) for cols, r, jac in priors]
        r = state.residuals
        ftf = st.normal(fc, fg)
        grad_r = st.gradient(fc, fg, np.ascontiguousarray(r.T))
        norm_r = st.reduced_vector(np.diagonal(ftf.cc, axis1=1, axis2=2), np.diagonal(ftf.gg))
        for cols, rp, jac in priors:
            np.add.at(grad_r, cols, np.einsum("mki,mk->mi", jac, rp))
            np.add.at(norm_r, cols, np.einsum("mki,mki->mi", jac, jac))
        lin = _Linearization(
            fc=fc,
            fg=fg,
            e=e,
            priors=priors,
            grad_r=grad_r,
            grad_p=self.point_sums(e[0, i] * r[0] + e[1, i] * r[1] for i in range(3)),
            norm_r=norm_r,
            ftf=ftf,
            prior_values=self._prior_values(priors) if priors else None,
            ee=self.point_sums(e[0, a] * e[0, b] + e[1, a] * e[1, b] for a, b in _PAIRS3),
        )
        self.timings["jacobians"] += time.perf_counter() - t0
        self.last_linearization = lin
        return lin

    def _global_map(self, m):
        """The model's J_global = J_camera·M_c (``m`` (C, dc, dg) from its global_from_camera) in
        scaled coordinates: a :class:`~.reduced.GlobalMap` of the observed cameras."""
        st = self.structure
        scale_c = self.scale[0][: st.num_cameras * st.dc].reshape(st.num_cameras, st.dc)[st.observed_cameras]
        return GlobalMap(m[st.observed_cameras] / scale_c[:, :, None] * self.scale[0][st.global_columns][None, None, :])

    def _prior_rows(self, prior, state):
        """One prior block as (reduced columns (M, q), residuals (M, m), Jacobian (M, m, q))."""
        st = self.structure
        cams, r, jcam, jglob = prior.linearize(state.cameras, state.globals_)
        parts, cols = [], []
        if cams is not None:
            parts.append(jcam)
            cols.append(st.camera_columns(np.asarray(cams, dtype=np.int64)))
        if jglob is not None:
            parts.append(jglob)
            cols.append(np.broadcast_to(st.global_columns, (len(r), st.dg)))
        return np.hstack(cols), r, np.concatenate(parts, axis=2)

    def _prior_values(self, priors):
        """Σ JᵀJ of the prior rows as values at the structure's extra entries (set once)."""
        columns = [c for c, _, _ in priors]
        if self._prior_columns is None:
            self._prior_columns = columns
            rows = [np.repeat(c, c.shape[1], axis=1) for c in columns]
            cols = [np.tile(c, (1, c.shape[1])) for c in columns]
            self.structure.set_extra(np.concatenate([r.ravel() for r in rows]), np.concatenate([c.ravel() for c in cols]))
        elif any(a.shape != b.shape or not np.array_equal(a, b) for a, b in zip(columns, self._prior_columns)):
            raise ValueError("a prior block changed the variables it touches between linearisations")
        return np.concatenate([np.einsum("mki,mkj->mij", jac, jac).ravel() for _, _, jac in priors])

    # ---- the step -----------------------------------------------------------------------
    def step(self, lin: _Linearization, radius, state):
        """Solve (JᵀJ + D²)·y = −g in scaled coordinates; (y_r, y_p (3, P), model decrease) or None."""
        st, o, ee = self.structure, self.options, lin.ee
        t0 = time.perf_counter()
        d_r = np.clip(lin.norm_r, o.min_lm_diagonal, o.max_lm_diagonal) / radius
        d_p = np.clip(ee[[0, 3, 5]], o.min_lm_diagonal, o.max_lm_diagonal) / radius
        v = Cholesky3(ee[0] + d_p[0], ee[1], ee[2], ee[3] + d_p[1], ee[4], ee[5] + d_p[2])
        if not v.ok:
            return None
        ztz, pairs, ztu = st.eliminate(v, lin.e, lin.fc, lin.fg, lin.grad_p)
        s = st.assemble(lin.ftf - ztz, pairs, d_r, lin.prior_values, bordered=True)
        rhs = ztu - lin.grad_r  # −g_c + Σ_j Z_jᵀ·L⁻¹·g_p
        self.timings["schur"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        y_r = st.solve(s, rhs)
        self.timings["solve"] += time.perf_counter() - t0
        if y_r is None or not np.all(np.isfinite(y_r)):
            return None
        t0 = time.perf_counter()
        f_step = np.ascontiguousarray(st.apply(lin.fc, lin.fg, y_r).T)  # (2, N) = F_j·y
        e = lin.e
        back = self.point_sums(e[0, i] * f_step[0] + e[1, i] * f_step[1] for i in range(3))
        y_p = -v.solve_upper(v.solve_lower(lin.grad_p + back))
        model_r = f_step  # += E_j·y_p, chunk by chunk; then ½‖r + model_r‖² − ½‖r‖² term by term
        for s, t in st.chunks:
            model_r[:, s:t] += np.einsum("kin,in->kn", e[:, :, s:t], np.take(y_p, self.point_index[s:t], axis=1))
        terms = 0.5 * model_r
        terms += state.residuals
        terms *= model_r
        change = -float(np.sum(terms))
        del terms
        for cols, rp, jac in lin.priors:
            mp = np.einsum("mki,mi->mk", jac, y_r[cols])
            change -= float(np.sum(mp * (rp + 0.5 * mp)))
        self.timings["back_substitution"] += time.perf_counter() - t0
        return y_r, y_p, change

    def retract(self, state, y_r, y_p):
        """Unscale the step and apply it; returns the candidate parameters and ‖δ‖."""
        st = self.structure
        scale_r, scale_p = self.scale
        delta_r, delta_p = y_r * scale_r, (y_p * scale_p).T
        delta_c = delta_r[: st.num_cameras * st.dc].reshape(st.num_cameras, st.dc)
        cams = self.model.retract_cameras(state.cameras, delta_c)
        glob = state.globals_
        if st.dg:
            glob = self.model.retract_globals(state.globals_, delta_r[st.num_cameras * st.dc :])
        norm = float(np.sqrt(np.dot(delta_r, delta_r) + np.sum(delta_p * delta_p)))
        return cams, state.points + delta_p, glob, norm

    def gradient_max_norm(self, lin) -> float:
        """max |g| of the unscaled gradient (Ceres' gradient_max_norm for Euclidean blocks)."""
        scale_r, scale_p = self.scale
        return max(float(np.max(np.abs(lin.grad_r / scale_r), initial=0.0)), float(np.max(np.abs(lin.grad_p / scale_p), initial=0.0)))


_PAIRS3 = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # unique entries of a symmetric 3×3


def _lm_loop(solver: _Solver, state: _State, callback=None):
    """Ceres' trust-region iteration (the rule: :class:`~dgeo_graph.estimate.damping.TrustRegion`);
    returns (state, history, counts, termination, message); ``callback(iteration, cost)``
    after each successful step."""
    o = solver.options
    region = TrustRegion(o.initial_trust_region_radius, o.max_trust_region_radius, o.min_trust_region_radius, o.min_relative_decrease)
    history, ok_steps, bad_steps, invalid_run = [state.cost], 0, 0, 0
    lin = solver.linearize(state)
    if solver.gradient_max_norm(lin) <= o.gradient_tolerance:
        return state, history, (0, 0, 0), "gradient_tolerance", "gradient tolerance reached at the start"
    iteration = 0
    while True:
        if iteration >= o.max_iterations:
            return state, history, (ok_steps, bad_steps, 0), "max_iterations", f"{iteration} iterations"
        if region.exhausted:
            return state, history, (ok_steps, bad_steps, 0), "min_trust_region_radius", f"radius {region.radius:.3g}"
        iteration += 1
        stepped = solver.step(lin, region.radius, state)
        if stepped is None or not stepped[2] > 0.0:
            bad_steps += 1
            invalid_run += 1
            if invalid_run > o.max_consecutive_invalid_steps:
                return state, history, (ok_steps, bad_steps, 0), "invalid_steps", f"{invalid_run} consecutive invalid steps"
            region.rejected()
            continue
        invalid_run = 0
        y_r, y_p, model_change = stepped
        cams, pts, glob, step_norm = solver.retract(state, y_r, y_p)
        x_norm = float(np.sqrt(np.sum(state.cameras**2) + np.sum(state.points**2) + np.sum(np.asarray(state.globals_) ** 2)))
        if step_norm <= o.parameter_tolerance * (x_norm + o.parameter_tolerance):
            return state, history, (ok_steps, bad_steps, 1), "parameter_tolerance", f"|step| {step_norm:.3g} <= {o.parameter_tolerance:g} (|x| + tol)"
        candidate = solver.evaluate(cams, pts, glob)
        cost_change = state.cost - candidate.cost
        if abs(cost_change) <= o.function_tolerance * state.cost:
            return (
                state,
                history,
                (ok_steps, bad_steps, 1),
                "function_tolerance",
                f"|cost change|/cost {abs(cost_change) / state.cost:.3g} <= {o.function_tolerance:g}",
            )
        if region.accepts(cost_change, model_change):
            ok_steps += 1
            state = candidate
            history.append(state.cost)
            if callback is not None:
                callback(iteration, float(state.cost))
            region.accepted()
            lin = solver.last_linearization = None  # the old Jacobians go before the new ones are made
            lin = solver.linearize(state)
            if solver.gradient_max_norm(lin) <= o.gradient_tolerance:
                return state, history, (ok_steps, bad_steps, 0), "gradient_tolerance", "gradient tolerance reached"
        else:
            bad_steps += 1
            region.rejected()


def _check_inputs(model, cameras, points, camera_index, point_index, observed, globals_) -> None:
    """Shapes and index ranges, as one-line ValueErrors."""
    n = len(camera_index)
    if cameras.ndim != 2 or points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"cameras must be (C, k) and points (P, 3), got {cameras.shape} and {points.shape}")
    if len(point_index) != n or observed.shape != (n, 2) or n == 0:
        raise ValueError(
            f"need N > 0 observations with camera_index, point_index (N,) and observed (N, 2); got {camera_index.shape}, {point_index.shape}, {observed.shape}"
        )
    if camera_index.min() < 0 or camera_index.max() >= len(cameras) or point_index.min() < 0 or point_index.max() >= len(points):
        raise ValueError(f"observation indices out of range for {len(cameras)} cameras and {len(points)} points")
    if len(globals_) != model.global_dim:
        raise ValueError(f"the model has {model.global_dim} global parameters, got {len(globals_)}")


def solve_bundle(
    model,
    cameras,
    points,
    camera_index,
    point_index,
    observed,
    globals_=None,
    priors=(),
    options: SolverOptions | None = None,
    callback=None,
    keep_linearization: bool = False,
) -> BundleResult:
    """Bundle adjustment of ``model`` (see :mod:`.models`) by Levenberg–Marquardt.

    cameras: (C, k) camera blocks as the model reads them; points: (P, 3); camera_index,
    point_index: (N,) ints; observed: (N, 2) pixels; globals_: (dg,) or None; priors:
    prior blocks on cameras/globals. Observations behind their camera at the start
    (depth ≤ 0) are excluded from the whole run and reported in ``dropped``.
    ``callback(iteration, cost)``, if given, is called after each successful step.
    ``keep_linearization``: the result carries the last linearisation (:class:`FinalLinearization`;
    it holds the scaled Jacobians, ~0.3 kB per observation).
    """
    t_start = time.perf_counter()
    options = options or SolverOptions()
    cameras = np.array(cameras, dtype=np.float64)
    points = np.array(points, dtype=np.float64)
    globals_ = np.zeros(0) if globals_ is None else np.array(globals_, dtype=np.float64)
    camera_index = np.asarray(camera_index, dtype=np.int64)
    point_index = np.asarray(point_index, dtype=np.int64)
    observed = np.asarray(observed, dtype=np.float64)
    _check_inputs(model, cameras, points, camera_index, point_index, observed, globals_)
    in_front = model.project(cameras, points, globals_, camera_index, point_index)[1] > 0
    if not in_front.any():
        raise ValueError(f"none of the {len(in_front)} observations is in front of its camera")
    order = np.argsort(camera_index, kind="stable")
    order = order[in_front[order]]
    dropped = np.flatnonzero(~in_front)
    del in_front
    solver = _Solver(model, camera_index[order], point_index[order], observed[order], priors, options, len(cameras), len(points))
    threads = max(1, int(options.threads)) if solver.structure.linear_solver == "sparse" else 1
    solver.structure.workers = Workers(threads)
    try:
        with blas_threads(options.blas_threads if threads == 1 else threads), heap_reuse():
            state = solver.evaluate(cameras, points, globals_)
            initial = state.cost
            state, history, (ok, bad, last), termination, message = _lm_loop(solver, state, callback)
    finally:
        solver.structure.workers.close()
        solver.structure.release_buffers()
    final = None
    if keep_linearization:  # the LM linearises every accepted state: the last one is at the result
        lin = solver.last_linearization
        final = FinalLinearization(solver.structure, lin.fc, lin.fg, lin.e, lin.priors, state.residuals, solver.scale[0], order, solver.scale[1])
    timings = dict(solver.timings, total=time.perf_counter() - t_start)
    return BundleResult(
        cameras=state.cameras,
        points=state.points,
        globals_=state.globals_,
        initial_cost=initial,
        final_cost=state.cost,
        cost_history=history,
        iterations=ok + bad + last,
        successful_steps=ok,
        unsuccessful_steps=bad,
        termination=termination,
        message=message,
        used=np.sort(order),
        dropped=dropped,
        timings=timings,
        linearization=final,
        factorization=solver.structure.factorization,
    )
