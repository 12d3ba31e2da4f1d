"""DAQP on every robot of a round in one compiled loop: DAQP's C entry point called from numba.

The filter solves one small QP per robot that violates its condition (3 variables, tens of
rows). DAQP's own solve of such a QP takes about as long as the Python around it (the
:class:`~cbfqp.solvers.solution.Solution`, the bound arrays, the residual check, the kept
rows), so :func:`solve_round` does all of it for the robots of one round in a single compiled
call: per robot the trust-region bounds, the data check of
:func:`~cbfqp.solvers.solution.checked_arrays`, DAQP's ``(bupper, blower)`` of
:func:`cbfqp.solvers.daqp_backend.solve_arrays`, the call of ``daqp_quadprog`` (the function
``daqp.solve`` calls) with the settings of :data:`cbfqp.solvers.daqp_backend.DEFAULTS`, the
residuals of :func:`~cbfqp.solvers.solution.make_solution`, the acceptance test of
:meth:`~cbfqp.solvers.solution.Solution.acceptable` and the kept rows of the filter. The
arithmetic is the same, in the same order, so the results are those of the per-robot path bit
for bit (``tests/test_daqp_batch.py`` compares both on random and recorded rounds).

``daqp_quadprog`` is reached through the extension module's exported symbol, with DAQP's
``DAQPProblem``, ``DAQPSettings`` and ``DAQPResult`` structs laid out by hand from DAQP's
headers. Those layouts change between DAQP releases, so the path is used only for the releases
in :data:`LAYOUT_VERSIONS`, and only after :func:`usable` has solved a few QPs both ways and
found them identical; otherwise the filter keeps the per-robot path (same results, slower).
"""

from __future__ import annotations

import ctypes
import functools
import importlib.metadata
import time
from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from cbfqp import kernels
from cbfqp.solvers.daqp_backend import _NO_LOWER, DEFAULTS

__all__ = ["LAYOUT_VERSIONS", "NO_ROWS", "RoundSolutions", "solve_round", "usable"]

#: DAQP releases whose struct layouts this module mirrors (read from their headers).
LAYOUT_VERSIONS = frozenset({"0.11.0"})
#: ``flag`` of a robot without rows (no QP: the caller takes the nominal action).
NO_ROWS = 0
#: ``flag`` of a robot whose QP data fail the check (the per-robot path raises the error).
BAD_DATA = -1000
#: ``flag`` added to DAQP's exit flag 1 when the solution is not acceptable (non-finite ``x``
#: or a primal residual above the tolerance): the next backend of the chain tries.
NOT_ACCEPTED = -2000


class _Settings(ctypes.Structure):
    """DAQP's ``DAQPSettings`` (``include/types.h``)."""

    _fields_ = [
        ("primal_tol", ctypes.c_double),
        ("dual_tol", ctypes.c_double),
        ("zero_tol", ctypes.c_double),
        ("pivot_tol", ctypes.c_double),
        ("progress_tol", ctypes.c_double),
        ("cycle_tol", ctypes.c_int),
        ("iter_limit", ctypes.c_int),
        ("fval_bound", ctypes.c_double),
        ("eps_prox", ctypes.c_double),
        ("eta_prox", ctypes.c_double),
        ("rho_soft", ctypes.c_double),
        ("rel_subopt", ctypes.c_double),
        ("abs_subopt", ctypes.c_double),
        ("sing_tol", ctypes.c_double),
        ("refactor_tol", ctypes.c_double),
        ("time_limit", ctypes.c_double),
        ("w_soft", ctypes.c_double),
        ("eq_reduction", ctypes.c_int),
        ("presolve", ctypes.c_int),
    ]


#: ``daqp.solve``'s keyword defaults for the settings ``DEFAULTS`` does not set (DAQP's
#: ``include/constants.h`` and ``daqp.pyx``).
_SOLVE_DEFAULTS: dict[str, float] = {
    "fval_bound": 1e30,
    "eta_prox": -1.0,
    "rho_soft": 1e-6,
    "rel_subopt": 0.0,
    "abs_subopt": 0.0,
    "sing_tol": 3.7e-11,
    "refactor_tol": 1e-9,
    "time_limit": 0.0,
    "w_soft": 0.0,
    "eq_reduction": 0,
    "presolve": 1,
}


@intrinsic
def _call_quadprog(typingctx: Any, address: Any, res: Any, problem: Any, settings: Any) -> Any:
    """``daqp_quadprog(res, problem, settings)`` at function address ``address`` (all four are
    integer addresses: the pointer is an argument, so the calling kernel can be cached)."""
    sig = types.void(types.intp, types.intp, types.intp, types.intp)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> None:
        byte_ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [byte_ptr, byte_ptr, byte_ptr])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [builder.inttoptr(a, byte_ptr) for a in args[1:]])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True)
def _solve_round(
    address: int,
    settings: np.ndarray,
    P: np.ndarray,
    q_all: np.ndarray,
    G: np.ndarray,
    b: np.ndarray,
    starts: np.ndarray,
    todo: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    a_lin: np.ndarray,
    trust: np.ndarray,
    use_trust: bool,
    no_lower: float,
    primal_tol: float,
    active_tol: float,
    floats: np.ndarray,
    ints: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """The loop of :func:`solve_round` (its docstring; ``trust [2]`` read only with
    ``use_trust``).

    Every buffer DAQP reads or writes through a pointer is a view of an argument: ``floats``
    (``3 + 3 S`` float64: ``x``, then DAQP's ``bupper``, ``blower`` and the duals, ``S = 3 + M``
    each) and ``ints`` (``18 + S`` int64: the ``DAQPProblem`` and ``DAQPResult`` structs, then
    the constraint senses as int32). Numba frees an array it allocated itself after its last
    use in the code, which for an array only reached through its address would be before the
    call."""
    size = (floats.shape[0] - 3) // 3
    x = floats[:3]
    upper = floats[3 : 3 + size]
    lower = floats[3 + size : 3 + 2 * size]
    lam = floats[3 + 2 * size :]
    problem = ints[:10]  # DAQPProblem: int n, m, ms; 7 pointers; int nh, problem_type
    result = ints[10:18]  # DAQPResult: x, lam, fval, soft_slack, int exitflag, iter, ...
    sense = ints[18:].view(np.int32)
    count = todo.shape[0]
    values = np.zeros((count, 5))  # v, w, eps, primal and dual residual
    values[:, 3:] = np.nan
    status = np.zeros((3, count + 1), np.int64)  # flag, iterations; row offsets [count + 1]
    flag, iterations, offsets = status[0], status[1], status[2]
    for i in range(count):
        k = todo[i]
        offsets[i + 1] = offsets[i] + starts[k + 1] - starts[k]
    tight = np.zeros(offsets[count], np.bool_)
    duals = np.zeros(offsets[count])
    problem_int = problem.view(np.int32)
    result_int = result.view(np.int32)
    lo_b = np.empty(3)
    hi_b = np.empty(3)
    for i in range(count):
        k = todo[i]
        lo, hi = starts[k], starts[k + 1]
        m = hi - lo
        if m == 0:
            flag[i] = NO_ROWS
            continue
        lo_b[:] = lb
        hi_b[:] = ub
        if use_trust:  # as cbfqp.qp.trust_bounds
            lo_b[0] = max(lb[0], a_lin[k, 0] - trust[0])
            lo_b[1] = max(lb[1], a_lin[k, 1] - trust[1])
            hi_b[0] = min(ub[0], a_lin[k, 0] + trust[0])
            hi_b[1] = min(ub[1], a_lin[k, 1] + trust[1])
        q = q_all[k]
        rows = G[lo:hi]
        h = b[lo:hi]
        if kernels.qp_data_error(P, q, rows, h, lo_b, hi_b) != 0:
            flag[i] = BAD_DATA
            continue
        upper[:3] = hi_b
        upper[3 : 3 + m] = h
        lower[:3] = lo_b
        lower[3 : 3 + m] = no_lower
        sense[: 3 + m] = 0
        problem_int[0], problem_int[1], problem_int[2] = 3, 3 + m, 3
        problem[2] = P.ctypes.data
        problem[3] = q.ctypes.data
        problem[4] = rows.ctypes.data
        problem[5] = upper.ctypes.data
        problem[6] = lower.ctypes.data
        problem[7] = sense.ctypes.data
        problem[8] = 0  # break points (none), then nh = 0 and problem_type = 0 (a QP)
        problem[9] = 0
        result[:] = 0
        result[0] = x.ctypes.data
        result[1] = lam.ctypes.data
        _call_quadprog(address, result.ctypes.data, problem.ctypes.data, settings.ctypes.data)
        flag[i] = result_int[8]
        iterations[i] = result_int[9]
        if flag[i] != 1:
            continue
        if not np.isfinite(x[0] + x[1] + x[2]):
            flag[i] = NOT_ACCEPTED + 1
            continue
        _, violation, dual_residual = kernels.qp_residuals(
            P, q, rows, h, lo_b, hi_b, x, lam[3 : 3 + m], lam[:3]
        )
        values[i, 3], values[i, 4] = violation, dual_residual
        if not violation <= primal_tol:
            flag[i] = NOT_ACCEPTED + 1
            continue
        v = min(max(x[0], lb[0]), ub[0])  # the action box: (v, w) of lb, ub
        w = min(max(x[1], lb[1]), ub[1])
        eps = max(x[2], 0.0)
        values[i, 0], values[i, 1], values[i, 2] = v, w, eps
        kept, clipped = kernels.kept_rows(rows, h, (v, w, eps), lam[3 : 3 + m], active_tol)
        tight[offsets[i] : offsets[i + 1]] = kept
        duals[offsets[i] : offsets[i + 1]] = clipped
    return values, status, tight, duals


class RoundSolutions:
    """What :func:`solve_round` found, per robot ``i`` of its ``todo`` (``T`` robots).

    ``values [T, 5]``: ``(v, w, eps)`` (m/s, rad/s, m; ``v``, ``w`` clipped into ``lb``, ``ub``,
    ``eps >= 0``) where accepted, then the primal (m) and dual residuals (NaN where DAQP found
    nothing). ``status [3, T + 1]`` int64: DAQP's exit flag (1: solved and accepted), or
    :data:`NO_ROWS`, :data:`BAD_DATA`, ``NOT_ACCEPTED + 1``; DAQP's iterations; and the row
    offsets: the ``tight`` flags and the duals (clipped at 0) of robot ``i``'s rows are at
    ``status[2, i]:status[2, i + 1]`` (the last column holds only the final offset).
    ``seconds``: the wall time of the whole call.
    """

    __slots__ = ("duals", "seconds", "status", "tight", "values")

    def __init__(self, arrays: tuple[np.ndarray, ...], seconds: float) -> None:
        self.values, self.status, self.tight, self.duals = arrays
        self.seconds = seconds


def _settings_buffer(options: dict[str, Any]) -> np.ndarray:
    """``DAQPSettings`` of ``options`` over ``daqp.solve``'s defaults, as bytes in an array."""
    values = _SOLVE_DEFAULTS | options
    packed = _Settings(**{name: values[name] for name, _ in _Settings._fields_})
    return np.frombuffer(bytes(packed), dtype=np.uint8).copy()


@functools.cache
def _entry() -> tuple[int, np.ndarray] | None:
    """``(daqp_quadprog's address, the settings buffer)``, None where DAQP's release is not in
    :data:`LAYOUT_VERSIONS` or the symbol is missing."""
    try:
        import daqp

        if importlib.metadata.version("daqp") not in LAYOUT_VERSIONS:
            return None
        address = ctypes.cast(ctypes.CDLL(daqp.__file__).daqp_quadprog, ctypes.c_void_p).value
    except (ImportError, importlib.metadata.PackageNotFoundError, OSError, AttributeError):
        return None
    return (address, _settings_buffer(DEFAULTS)) if address else None


def solve_round(
    P: np.ndarray,
    q_all: np.ndarray,
    G: np.ndarray,
    b: np.ndarray,
    starts: np.ndarray,
    todo: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    a_lin: np.ndarray,
    trust: np.ndarray | None,
    primal_tol: float,
    active_tol: float,
) -> RoundSolutions:
    """Solve the QP of each robot ``k`` of ``todo`` ``[T]`` (int64) with DAQP, in one call.

    Robot ``k``'s QP: ``min 1/2 x'Px + q_all[k]'x`` over ``x = (v, w, eps)`` s.t. the rows
    ``G[starts[k]:starts[k + 1]] x <= b[...]`` (``G [M, 3]`` C-contiguous, ``b [M]`` m,
    ``starts [N + 1]`` int64) and ``lb <= x <= ub [3]``, the ``(v, w)`` bounds narrowed to
    ``a_lin[k] +- trust`` (``[N, 2]``, ``[2]``, m/s and rad/s) when ``trust`` is given. Requires
    :func:`usable`. Returns a :class:`RoundSolutions`."""
    entry = _entry()
    assert entry is not None, "solve_round needs usable()"
    address, settings = entry
    # a private copy: DAQP writes to its settings in modes the filter does not use (branch and
    # bound, AVI), and concurrent calls must never share what it could write
    settings = settings.copy()
    use_trust = trust is not None
    start = time.perf_counter()
    size = 3 + G.shape[0]
    arrays = _solve_round(
        address, settings, P, q_all, G, b, starts, todo, lb, ub, a_lin,
        trust if use_trust else lb[:2], use_trust, _NO_LOWER, primal_tol, active_tol,
        np.empty(3 + 3 * size), np.zeros(18 + size, np.int64),
    )  # fmt: skip
    return RoundSolutions(arrays, time.perf_counter() - start)


@functools.cache
def usable() -> bool:
    """Whether :func:`solve_round` may be used: DAQP's release is in :data:`LAYOUT_VERSIONS`
    and a few QPs (solved, with active rows, and infeasible) give the same ``x``, duals, exit
    flag and iterations through ``daqp.solve`` and through the compiled call, bit for bit."""
    if _entry() is None:
        return False
    import daqp

    rng = np.random.default_rng(0)
    P = np.diag([2.0, 2.0, 2e3])
    lb, ub = np.array([0.0, -1.5, 0.0]), np.array([1.0, 1.5, 1e3])
    for rows, offset in ((12, 0.5), (30, -0.2), (4, -5.0)):
        G = rng.normal(size=(rows, 3))
        G[:, 2] = -1.0 if offset > -1.0 else 0.0  # the last: no slack, infeasible
        b = rng.normal(size=rows) + offset
        q = np.array([-1.0, 0.3, 0.0])
        upper, lower = kernels.daqp_bounds(lb, ub, b, _NO_LOWER)
        x, _, flag, info = daqp.solve(P, q, G, upper, lower, np.zeros(3 + rows, np.intc),
                                      **DEFAULTS)  # fmt: skip
        got = solve_round(P, q[None], G, b, np.array([0, rows]), np.array([0]), lb, ub,
                          np.zeros((1, 2)), None, np.inf, 0.0)  # fmt: skip
        if got.status[0, 0] != flag or got.status[1, 0] != info["iterations"]:
            return False
        if flag == 1:
            lam = np.asarray(info["lam"])
            if not (np.array_equal(got.values[0, :3], x) and
                    np.array_equal(got.duals, np.maximum(lam[3:], 0.0))):  # fmt: skip
                return False
    return True
